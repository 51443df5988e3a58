"""The supervisor: turns a LaunchPlan into processes and keeps them up.

It hosts this host's Zenoh router and starts the plan's components. By default
(``start:=parallel``) every enabled component starts at once, and each waits itself for what
it needs (the controller manager for the RT driver's shared memory); with ``start:=ordered``
each starts once the enabled components its registry entry names in ``after`` run (the RT
driver, then the controller manager, then the planner, bridge and AI server). A component
counts as ready when its liveliness token ``plem/<robot>/alive/<component>`` appears.

Each component's process is a :class:`ComponentProcess`, an explicit state machine (as
supervisord's ``Subprocess``): it owns its state and every transition, each commented with
its edge (:data:`EDGES`)::

    stopped --start--> starting --token--> running --exit/hang--> backoff --delay--> starting
    starting|running --exit, policy spent--> failed
    starting|running --shutdown, restart, dependency failed--> stopping --gone--> stopped
    unavailable: enabled, but this version has no such node (reported, never started)

Every stop is one escalation, driven by time in the loop: SIGINT, SIGTERM after the
component's ``stop_timeout``, SIGKILL (to its process group) after another. Shutdown, an
operator's restart (``plem restart``) and the stop of what starts after a component that
gave up all use it, so the loop never waits on a process: a component that ignores SIGINT
and SIGTERM delays nothing but its own exit, and the status keeps its rate meanwhile. A
hung component, or one not ready in time, is SIGKILLed at once and restarted once its
process is gone.

Each component's restart policy (plem_runtime.launch.restart_policy) comes from the plan:
its entry in the integrated launcher (``bringup/plem_launch.py``) with a launch file's
overrides. A component that exits 78 (``ExitCode.CONFIG``: a user error a restart cannot fix,
such as a second RT driver for a robot that has one) fails at once, whatever its policy; when
every component that failed did so, the launch exits 78 too (systemd:
RestartPreventExitStatus=78). A launch stopped while a component is down after a failure (in
its back-off, or restarting) exits 1, never 0. With ``start:=parallel``, what starts after a
component that gave up stops too, as it would never have started one after another.

A crash of one component does not stop the others. The declared dependency: when rt_driver
dies, the controller manager's hardware interface sees it go (heartbeat) and holds; the
supervisor logs it and restarts the driver, and the controller manager re-attaches.

A hung component (SIGSTOP, a deadlock) loses its token when its Zenoh lease expires (1 s);
the supervisor then kills it and restarts it like a crash.

Each component is a fork of a pre-imported fork server (plem_runtime.launch.fork_server,
``fork_server:=true``, the default) made the supervisor's own child, or, with
``fork_server:=false`` or once its server is gone, a fresh ``python -P -m <node>``. Its
output goes through plem_runtime.launch.log_output. A spawn through a server never waits for
its answer (the first waits for the server's imports, and a server hung in one never
answers): the component stays ``starting`` with no process while each pass looks for the
answer; a server that fails or does not answer within the component's ``ready_timeout``
leaves it to a fresh process, and the shutdown gives the request up.

Shutdown (SIGINT/SIGTERM): the arm first. The signal handler itself sends SIGINT to the RT
driver (:meth:`Supervisor.stop_the_arm`), so its category-1 stop starts at once, whatever the
supervision loop is doing; then every other component gets SIGINT at the same time, and each
escalates on its own clock. The RT driver's ``stop_timeout`` covers its stop_time_bound.
Children run in their own process groups (a terminal's Ctrl-C reaches only the supervisor)
and die with it if it is killed (PR_SET_PDEATHSIG and a parent watch, see
plem_runtime.launch.node_runtime).
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import importlib.util
import enum
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from plem_runtime import secrets
from plem_runtime.bus import keys
from plem_runtime.bus import messages as m
from plem_runtime.bus.session import instance_id
from plem_runtime.plan import LaunchPlan
from plem_runtime.launch.fork_server import (ForkedProcess, ForkServerError, ForkServers,
                                             PendingSpawn)
from plem_runtime.launch.launch_folder import plan_file
from plem_runtime.launch.log_output import LogPump, Output
from plem_runtime.errors import ExitCode
from plem_runtime.launch.restart_policy import (ARM, RestartPolicy, backoff_delay, plan_policy,
                                                restart_wanted)


class State(enum.Enum):
    STOPPED = "stopped"
    STARTING = "starting"
    RUNNING = "running"
    BACKOFF = "backoff"
    STOPPING = "stopping"
    FAILED = "failed"
    #: it ended by itself with exit 0, and its policy restarts only failures (systemd's and
    #: supervisord's meaning of a clean exit): it stays down until an operator restarts it
    EXITED = "exited"
    UNAVAILABLE = "unavailable"


#: Every edge a component process may take, and why (ComponentProcess.transition refuses any
#: other, naming the component and the states it could go to).
EDGES = {
    State.STOPPED: {
        State.STARTING,  # the launch, its dependencies running, or an operator's restart
        State.UNAVAILABLE,  # enabled, but this version has no such node
    },
    State.STARTING: {
        State.RUNNING,  # its liveliness token appeared
        State.BACKOFF,  # it exited or was not ready in time, and its policy restarts it
        State.FAILED,  # the same, and its policy is spent (or a configuration error)
        State.STOPPING,  # the shutdown, an operator's restart, or a dependency failed
        # not started (the launch stopped during its spawn, or while its fork server's
        # answer was pending), or no process to stop at the shutdown
        State.STOPPED,
        State.EXITED,  # a clean exit its policy does not restart
    },
    State.RUNNING: {
        State.BACKOFF,  # it exited or hung, and its policy restarts it
        State.FAILED,  # the same, and its policy is spent (or a configuration error)
        State.STOPPING,  # the shutdown, an operator's restart, or a dependency failed
        State.STOPPED,  # no process at the shutdown
        State.EXITED,  # a clean exit its policy does not restart
    },
    State.BACKOFF: {
        State.STARTING,  # the back-off elapsed (and the process it killed is gone)
        State.STOPPED,  # the shutdown, an operator's restart, or a dependency failed
    },
    State.STOPPING: {
        State.STOPPED,  # its process is gone (exited or killed), or none ran (the shutdown)
    },
    State.FAILED: {
        State.STOPPED,  # an operator's restart: it starts again
    },
    State.EXITED: {
        State.STOPPED,  # an operator's restart: it starts again
    },
    State.UNAVAILABLE: set(),
}

#: The one stop escalation: the signal after each, ``stop_timeout`` later.
#: s between two supervision passes while a component is on its way, and once all settled
POLL = 0.02
STEADY_POLL = 0.1
_MOVING_STATES = (State.STOPPED, State.STARTING, State.BACKOFF, State.STOPPING)

ESCALATION = {signal.SIGINT: signal.SIGTERM, signal.SIGTERM: signal.SIGKILL}


class _Stopping(Exception):
    """A component's start given up because the launch is stopping."""


class _TransitionError(RuntimeError):
    """An edge EDGES does not allow: a bug of this module, never caught (private: no caller
    can do anything about it but report it)."""


def signal_name(number: int) -> str:
    """SIGTERM, SIGRTMIN+1, or 'signal 99': never raises (signal.Signals does for real-time
    signals, which crashed the supervisor when a component was killed by one)."""
    try:
        return signal.Signals(number).name
    except ValueError:
        rtmin, rtmax = getattr(signal, "SIGRTMIN", 0), getattr(signal, "SIGRTMAX", -1)
        if rtmin <= number <= rtmax:
            return f"SIGRTMIN+{number - rtmin}"
        return f"signal {number}"


Log = Callable[[str, str], None]


@dataclass
class ComponentProcess:
    """One component's process as the supervisor runs it (the launch file's component type is
    plem_runtime.launch.launch_file.Component): its state, its process, its restart count
    and its stop in progress. Each change of state is a method here, commented with its
    edge; the supervisor decides when (dependencies, the shutdown, an operator's request,
    spawning), this object how. No method waits on the process."""

    name: str
    policy: RestartPolicy
    node: str = ""  # the module run as python -P -m <node>
    after: tuple[str, ...] = ()  # started once these (when enabled) run
    enabled: bool = True
    state: State = State.STOPPED
    proc: "subprocess.Popen | ForkedProcess | None" = None
    restarts: int = 0
    started_at: float = 0.0
    ready_at: float = 0.0
    retry_at: float = 0.0
    exit_code: int | None = None
    reason: str = ""
    restart_times: collections.deque = field(default_factory=collections.deque)
    lost_token_at: float = 0.0
    #: a stop in progress: the signal sent last (SIGINT, SIGTERM, SIGKILL) and when to send
    #: the next; the supervision loop advances it, never waits on it
    stop_signal: int = 0
    stop_deadline: float = 0.0
    #: the reason its STOPPING -> STOPPED edge gives, with {code} for its exit code
    stopped_reason: str = ""
    #: its exit counts for the launch's: a stop the shutdown began (not a restart's)
    stop_counts: bool = False
    forced: bool = False  # a signal had to follow SIGINT
    #: its last run ended in a failure, and it has not been running since (a launch that
    #: stops then is no success)
    failed_last: bool = False
    #: STARTING with no process yet: its fork server's answer is awaited (the loop polls
    #: it), and how to start it fresh if the server fails
    pending: PendingSpawn | None = None
    fresh: "Callable[[], subprocess.Popen] | None" = None

    def transition(self, new: State, reason: str, log: Log) -> None:
        if new not in EDGES[self.state]:
            raise _TransitionError(
                f"component {self.name}: {self.state.value} -> {new.value} is not a "
                f"transition; from {self.state.value} it can go to "
                f"{', '.join(s.value for s in EDGES[self.state]) or 'nothing'}")
        old = self.state
        self.state = new
        self.reason = reason
        log("plem_launch", f"{'ERROR' if new is State.FAILED else 'INFO'}: {self.name}: "
                           f"{old.value} -> {new.value} ({reason})")

    @property
    def pid(self) -> int | None:
        return self.proc.pid if self.proc is not None else None

    def reap(self) -> bool:
        """Polls its process, which reaps one that ended (a process a failure SIGKILLed is
        never waited for); True when none of its own is left."""
        return self.proc is None or self.proc.poll() is not None

    # starting -----------------------------------------------------------------------------
    def starting(self, reason: str, log: Log) -> None:
        # STOPPED|BACKOFF -> STARTING: the supervisor spawns its process next (it may
        # stay STARTING with no process while its fork server answers)
        self.transition(State.STARTING, reason, log)
        self.proc = None
        self.pending = self.fresh = None

    def spawned(self, proc, now: float, log: Log) -> None:
        """Its process runs (still STARTING: ready once its token appears)."""
        self.proc = proc
        self.started_at = now
        self.exit_code = None
        self.lost_token_at = 0.0
        log("plem_launch", f"INFO: {self.name}: started, pid {self.pid}")

    def not_started(self, why: str, log: Log) -> None:
        # STARTING -> STOPPED: the launch stopped during its spawn; no process to stop
        self.proc = None
        self.pending = self.fresh = None
        self.transition(State.STOPPED, f"not started: {why}", log)

    # watching it run ---------------------------------------------------------------------
    def watch(self, now: float, token: bool, robot: str, log: Log) -> bool:
        """One look at a STARTING or RUNNING process: its exit, its token, a start that
        never got ready, a hang (the token gone while the process lives). True when its
        state changed."""
        code = self.proc.poll()
        if code is not None:
            self.exit_code = code
            return self.fail(f"exited with code {code}" if code >= 0 else
                             f"killed by {signal_name(-code)}", now, log)
        if self.state is State.STARTING:
            if token:
                # STARTING -> RUNNING: its liveliness token appeared
                self.ready_at = now
                self.failed_last = False
                self.transition(State.RUNNING, f"token plem/{robot}/alive/{self.name} "
                                               f"appeared after {now - self.started_at:.2f} s",
                                log)
                return True
            if now - self.started_at > self.policy.ready_timeout:
                self.exit_code = None
                return self.fail(f"not ready after {self.policy.ready_timeout:g} s", now, log)
        elif not token:
            if not self.lost_token_at:
                self.lost_token_at = now
            elif now - self.lost_token_at > 0.3:
                self.exit_code = None
                return self.fail("its liveliness token vanished while the process lives "
                                 "(hung?); killed", now, log)
        else:
            self.lost_token_at = 0.0
        return False

    def kill(self) -> None:
        """SIGKILL to its process group, and no wait: the loop reaps it (:meth:`reap`), and
        it starts again only once it is gone."""
        if self.proc is not None and self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.proc.pid, signal.SIGKILL)

    def fail(self, why: str, now: float, log: Log) -> bool:
        """A start that failed, a crash or a hang: back off and restart, or give up, as its
        policy says. A process still alive (hung, never ready) is SIGKILLed first. True
        (its state changed)."""
        self.kill()
        policy = self.policy
        while self.restart_times and now - self.restart_times[0] > policy.window:
            self.restart_times.popleft()
        if self.exit_code == ExitCode.CONFIG:  # what the user must fix: its error said once
            self.failed_last = True
            # STARTING|RUNNING -> FAILED: a configuration error, which a restart cannot fix
            self.transition(State.FAILED, f"{why}: a configuration error, which a restart "
                                          "cannot fix; not restarted", log)
        elif not restart_wanted(policy, self.exit_code):
            # STARTING|RUNNING -> EXITED (a clean exit) or FAILED: its policy restarts
            # neither (a STOPPED one would start again in the next pass)
            self.transition(State.EXITED if self.exit_code == 0 else State.FAILED,
                            f"{why}; restart policy '{policy.mode}'", log)
        elif len(self.restart_times) >= policy.max_restarts:
            # STARTING|RUNNING -> FAILED: its policy's restarts are spent
            self.transition(State.FAILED, f"{why}; {policy.max_restarts} restarts within "
                                          f"{policy.window:g} s, giving up", log)
        else:
            self.restart_times.append(now)
            self.restarts += 1
            # a clean exit (``always`` restarts it too) is no failure: a launch stopped in
            # its back-off still ran as asked
            self.failed_last = self.exit_code != 0
            delay = backoff_delay(policy, len(self.restart_times))
            self.retry_at = now + delay
            # STARTING|RUNNING -> BACKOFF: restarted after its back-off
            self.transition(State.BACKOFF, f"{why}; restart {self.restarts} in {delay:g} s",
                            log)
        return True

    def backoff_elapsed(self, now: float) -> bool:
        """Its back-off is over and the process it ended is gone: it may start again."""
        return now >= self.retry_at and self.reap()

    # stopping ----------------------------------------------------------------------------
    def stop(self, now: float, reason: str, stopped_reason: str, log: Log, *,
             counts: bool = False, sent_at: float | None = None) -> None:
        """Begin the one stop escalation: SIGINT now (or, with ``sent_at``, the SIGINT the
        signal handler sent then); :meth:`advance_stop` does the rest. ``stopped_reason``
        is what its STOPPING -> STOPPED edge will say ({code}: its exit code)."""
        # STARTING|RUNNING -> STOPPING: the shutdown, an operator's restart, or a
        # dependency that gave up
        self.transition(State.STOPPING, reason, log)
        self.stopped_reason, self.stop_counts, self.forced = stopped_reason, counts, False
        if sent_at is None:
            self._signal(signal.SIGINT, now)
        else:
            self.stop_signal = signal.SIGINT
            self.stop_deadline = sent_at + self.policy.stop_timeout

    def advance_stop(self, now: float, log: Log) -> bool:
        """One step of a stop in progress, never a wait: once its process is gone, STOPPING
        -> STOPPED (True); still running past its deadline, the next signal."""
        code = self.proc.poll()
        if code is None:
            if now >= self.stop_deadline:
                log("plem_launch", f"WARNING: {self.name} did not stop after "
                                   f"{signal_name(self.stop_signal)}")
                self.forced = True
                self._signal(ESCALATION.get(self.stop_signal, signal.SIGKILL), now)
            return False
        self.stopped(code, log)
        return True

    def stopped(self, code: int, log: Log) -> None:
        # STOPPING -> STOPPED: its process is gone
        self.exit_code = code
        self.stop_signal = 0
        self.transition(State.STOPPED, self.stopped_reason.format(code=code), log)

    def _signal(self, sig: int, now: float) -> None:
        self.stop_signal = sig
        self.stop_deadline = now + self.policy.stop_timeout
        try:
            if sig == signal.SIGKILL:
                os.killpg(self.proc.pid, sig)  # what it started goes too
            else:
                self.proc.send_signal(sig)
        except ProcessLookupError:
            pass


class Supervisor:
    """Runs a plan's components: one loop (:meth:`run`) that starts each when it may, looks
    at each process, advances every stop in progress, answers operators' restarts and
    publishes the status, and waits on no process."""

    def __init__(self, plan: LaunchPlan, plan_file: Path, *, bus, out: Output | None = None,
                 restart_mode: str | None = None,
                 on_ready: Callable[[], None] | None = None,
                 publish_status: bool = True, forks: ForkServers | None = None) -> None:
        self.plan = plan
        #: fork_server:=true: components start as forks of these (None: each with Popen)
        self.forks = forks
        self._fresh: set[str] = set()  # nodes whose fork server is gone
        #: Off for a supervisor of one part (plem-launch --only=...): several would disagree
        self.publish_status = publish_status
        self.plan_file = plan_file
        self.bus = bus
        self.out = out or Output()
        self.on_ready = on_ready
        self._on_ready_done = False
        self._was_ready = False  # every component ran at least once
        self.stop_event = threading.Event()
        self.components: list[ComponentProcess] = []
        # the plan's components, in start order, each with its policy from the plan (the
        # registry's, with the launch file's overrides); restart_mode overrides the mode
        # (never: under systemd, which restarts the unit itself)
        for cp in plan.components.values():
            policy = plan_policy(plan, cp.name)
            if restart_mode is not None:
                policy = dataclasses.replace(policy, mode=restart_mode)
            comp = ComponentProcess(cp.name, policy, node=cp.node, after=tuple(cp.after),
                                    enabled=cp.enabled, reason=cp.reason)
            if cp.enabled and importlib.util.find_spec(cp.node) is None:
                # STOPPED -> UNAVAILABLE: enabled, but this version has no such node
                comp.transition(State.UNAVAILABLE, "not available in this version",
                                self._quiet)
            self.components.append(comp)
        self.alive: set[tuple[str, str]] = set()  # (component, instance) of every token
        self._requests: queue.Queue = queue.Queue()
        self._alive_lock = threading.Lock()
        self._changed = threading.Event()
        self.ready = False
        self.exit_code = 0
        self._next_status = 0.0  # when the status is due again (1 Hz, and on every change)
        self.host = instance_id()  # the <host>-<pid> its children's tokens also carry

    # helpers ------------------------------------------------------------------------------
    def log(self, component: str, line: str) -> None:
        self.out(component, line)

    def _quiet(self, component: str, line: str) -> None:
        pass

    def _on_token(self, sample) -> None:
        import zenoh

        f = keys.fields(keys.ALIVE, sample.key_expr)
        if f is None:
            return
        token = (f["component"], f["instance"])
        with self._alive_lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self.alive.add(token)
            else:
                self.alive.discard(token)
        self._changed.set()

    def _has_token(self, comp: ComponentProcess) -> bool:
        """Does this supervisor's own child hold its token? The same component on another
        host (a policy host's AI server) has a token of its own, which must not count."""
        if comp.proc is None:
            return False
        with self._alive_lock:
            return (comp.name, instance_id(comp.proc.pid)) in self.alive

    def status(self) -> m.SupervisorStatus:
        now = time.monotonic()
        return m.SupervisorStatus(
            stamp=time.time(), robot=self.plan.robot_name, ready=self.ready,
            host=self.host,
            launch_dir=self.plan.launch_dir, simulated=list(self.plan.simulated),
            components=[m.ComponentStatus(
                name=c.name, enabled=c.enabled, state=c.state.value, pid=c.pid
                if c.state in (State.STARTING, State.RUNNING, State.STOPPING) else None,
                restarts=c.restarts,
                uptime=now - c.ready_at if c.state is State.RUNNING else 0.0,
                exit_code=c.exit_code, reason=c.reason) for c in self.components])

    def publish(self) -> None:
        if not self.publish_status:
            return
        try:
            self.bus.publish(keys.SUPERVISOR_STATUS, self.status())
        except Exception as exc:  # the bus is best effort; supervision goes on
            self.log("plem_launch", f"WARNING: could not publish the status: {exc}")

    # processes ------------------------------------------------------------------------------
    def _spawn(self, comp: ComponentProcess) -> "subprocess.Popen | PendingSpawn":
        """Its process started fresh, or its request sent to its fork server (answered
        later: :meth:`_poll_spawn`); never waits on the server."""
        # its own secret variables only, and the plan with only its own secret parameters
        # (plem_runtime.secrets); through the fork server, the secrets go beside the request
        env, own_secrets = secrets.component_env(os.environ, self.plan.secret_env(), comp.name)
        env["PLEM_SUPERVISOR_PID"] = str(os.getpid())
        env["PYTHONUNBUFFERED"] = "1"
        env["PLEM_SPAWNED_AT"] = repr(time.monotonic())  # PLEM_STARTUP_TIMES' zero
        env.pop("NOTIFY_SOCKET", None)  # only the supervisor speaks to systemd
        # -P: the working directory is never on sys.path, so a checkout or any folder the
        # user started plem-launch in cannot shadow the installed code; the child works in
        # the launch folder, so a relative path in the user's shell changes nothing either.
        argv = ["--plan", str(plan_file(self.plan_file.parent, self.plan.component(comp.name)))]
        cmd = [sys.executable, "-P", "-m", comp.node, *argv]
        cwd = self.plan.launch_dir or str(self.plan_file.parent)

        def fresh() -> "subprocess.Popen":
            return self._popen(cmd, {**env, **own_secrets}, cwd)

        if self.forks is not None and self.forks.alive(comp.node):
            try:
                comp.fresh = fresh
                return self.forks.request(comp.node, argv, env, cwd,
                                          timeout=comp.policy.ready_timeout,
                                          secret_env=own_secrets)
            except ForkServerError as exc:
                self._fork_failed(comp, exc)
        elif self.forks is not None and comp.node not in self._fresh:
            self._fresh.add(comp.node)  # said once
            self.log("plem_launch", f"WARNING: the fork server for {comp.name} is gone; "
                                    f"{comp.name} starts as a fresh process from now on")
        return fresh()

    def _fork_failed(self, comp: ComponentProcess, exc: ForkServerError) -> None:
        if self.stop_event.is_set():
            raise _Stopping(str(exc)) from None  # no fresh process to stop at once
        self.log("plem_launch", f"WARNING: {exc}; {comp.name} starts as a fresh process")

    @staticmethod
    def _popen(cmd: list[str], env: dict, cwd: str) -> "subprocess.Popen":
        # The child inherits this thread's signal mask (or the fork server's, which was
        # started the same way): SIGINT stays blocked until its stop
        # handlers exist (node_runtime.install_stop_handlers unblocks it). A Ctrl-C or a
        # shutdown right after the start waits, pending, and then stops the node through
        # them; it never lands as a KeyboardInterrupt in the interpreter's or an import's
        # start-up, where it printed a traceback, or was lost (seen: a planner that got
        # SIGINT while starting ran on until SIGTERM, 2 runs in 5).
        mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
        try:
            return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                    stdin=subprocess.DEVNULL, env=env,
                                    start_new_session=True, cwd=cwd)
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, mask)

    def _spawned(self, comp: ComponentProcess,
                 proc: "subprocess.Popen | ForkedProcess") -> None:
        """Its process exists: its output is read, and its ready timeout begins."""
        comp.pending = comp.fresh = None
        logdir = Path(self.plan.launch_dir) / "logs" if self.plan.launch_dir else None
        LogPump(comp.name, proc.stdout, self.out,
                logdir / f"{comp.name}.log" if logdir else None).start()
        comp.spawned(proc, time.monotonic(), self.log)

    def _start(self, comp: ComponentProcess, reason: str) -> None:
        comp.starting(reason, self.log)
        try:
            got = self._spawn(comp)
        except _Stopping as why:
            comp.not_started(str(why), self.log)
            return
        if isinstance(got, PendingSpawn):
            comp.pending = got  # STARTING, no process yet: _poll_spawn looks each pass
            return
        self._spawned(comp, got)

    def _poll_spawn(self, comp: ComponentProcess) -> bool:
        """One look at a pending spawn, never a wait: its process once the fork server
        answered (True), a fresh one if the server failed, nothing yet (False)."""
        try:
            proc = self.forks.poll(comp.pending)
        except ForkServerError as exc:
            try:
                self._fork_failed(comp, exc)
            except _Stopping as why:
                comp.not_started(str(why), self.log)
                return True
            proc = comp.fresh()
        if proc is None:
            return False
        self._spawned(comp, proc)
        return True

    def _cancel_spawn(self, comp: ComponentProcess) -> bool:
        """The shutdown, during a spawn: the request given up (True: it is not started), or
        the process its answer brought, which then stops as any (False)."""
        try:
            proc = self.forks.cancel(comp.pending)
        except Exception as exc:  # noqa: BLE001 - the shutdown goes on
            self.log("plem_launch", f"ERROR: cancelling {comp.name}'s spawn: "
                                    f"{type(exc).__name__}: {exc}")
            proc = None
        if proc is None:
            comp.not_started("the fork server did not answer: plem-launch is stopping",
                             self.log)
            return True
        self._spawned(comp, proc)
        return False

    def get(self, name: str) -> ComponentProcess:
        return next(c for c in self.components if c.name == name)

    def find(self, name: str) -> ComponentProcess | None:
        return next((c for c in self.components if c.name == name), None)

    def _may_start(self, comp: ComponentProcess) -> bool:
        """Dependency order (start:=ordered): each component waits for the enabled ones it
        starts after. start:=parallel: at once (each waits for what it needs itself)."""
        if self.plan.start == "parallel":
            return self._failed_dependency(comp) is None
        for dep in comp.after:
            d = self.get(dep)
            if d.enabled and d.state is not State.UNAVAILABLE and d.state is not State.RUNNING:
                return False
        return True

    def _failed_dependency(self, comp: ComponentProcess, seen: frozenset = frozenset()
                           ) -> str | None:
        """The component ``comp`` starts after (directly or not) that has failed, or None."""
        for dep in comp.after:
            d = self.find(dep)
            if d is None or dep in seen or not d.enabled:
                continue
            if d.state is State.FAILED:
                return dep
            found = self._failed_dependency(d, seen | {comp.name})
            if found:
                return found
        return None

    def _stop_dependents_of_failed(self, now: float) -> bool:
        """start:=parallel: what starts after a component that gave up stops too, as it would
        never have started one after another (a robot without its RT driver is no robot).
        The stop is the one escalation: the loop goes on meanwhile."""
        changed = False
        if self.plan.start != "parallel":
            return changed
        for comp in self.components:
            if comp.state not in (State.STARTING, State.RUNNING, State.BACKOFF) or \
                    comp.pending is not None:  # stopped once its spawn is answered
                continue
            dep = self._failed_dependency(comp)
            if dep is None:
                continue
            gone = f"{dep} failed: it starts after {dep}"
            if comp.state is State.BACKOFF:
                # BACKOFF -> STOPPED: a dependency gave up, so it does not start again
                comp.transition(State.STOPPED, gone, self.log)
            else:
                comp.stop(now, f"{dep} failed", f"{gone}; exit code {{code}}", self.log)
            changed = True
        return changed

    def _look(self, comp: ComponentProcess, now: float) -> bool:
        """One supervision pass over one component: start it when it may, advance its stop,
        or watch its process. True when its state changed."""
        if not comp.enabled or comp.state is State.UNAVAILABLE:
            return False
        if comp.state in (State.FAILED, State.EXITED):
            comp.reap()  # a process it SIGKILLed as it failed
            return False
        if comp.state is State.STOPPING:
            return comp.advance_stop(now, self.log)
        if comp.state in (State.STOPPED, State.BACKOFF) and self.stop_event.is_set():
            return False  # stopping (a spawn in this pass saw it): nothing starts any more
        if comp.state is State.STOPPED:
            # a process a failure SIGKILLed just before is reaped before the next starts
            if not self._may_start(comp) or not comp.reap():
                return False
            self._start(comp, "dependencies running"
                        if comp.after and self.plan.start != "parallel" else "launch")
            return True
        if comp.state is State.BACKOFF:
            if not comp.backoff_elapsed(now):
                return False
            self._start(comp, "back-off elapsed")  # BACKOFF -> STARTING
            return True
        if comp.pending is not None:  # STARTING, its fork server not yet answered
            return self._poll_spawn(comp)
        if not comp.watch(now, self._has_token(comp), self.plan.robot_name, self.log):
            return False
        if comp.state is State.FAILED:
            self.exit_code = 1  # a component given up: the launch did not run as asked
        if comp.name == ARM and comp.state is State.BACKOFF:
            cm = self.find("controller_manager")
            if cm is not None and cm.state is State.RUNNING:
                self.log("plem_launch", "WARNING: rt_driver is down: controller_manager "
                                        "holds (its hardware interface lost the driver) until "
                                        "it is back")
        return True

    def step(self, now: float) -> bool:
        """One supervision pass; returns True when something changed. Nothing once the
        launch is stopping: shutdown() owns the processes then (an RT driver that exits
        after stop_the_arm is no failure to restart)."""
        if self.stop_event.is_set():
            return False
        changed = self._stop_dependents_of_failed(now)
        for comp in self.components:
            changed |= self._look(comp, now)
        was_ready = self.ready
        self.ready = all(c.state is State.RUNNING for c in self.components
                         if c.enabled and c.state is not State.UNAVAILABLE)
        if self.ready and not was_ready:
            self._was_ready = True
            changed = True
            if self.on_ready and not self._on_ready_done:
                self._on_ready_done = True  # once per launch: a recovery never replays it
                self.on_ready()
        return changed

    def _publish_due(self, now: float, changed: bool) -> None:
        """The status on every change and at 1 Hz, in the loop and through the shutdown."""
        if changed or now >= self._next_status:
            self.publish()
            self._next_status = now + 1.0

    def _nothing_left(self) -> bool:
        """No component left running, and one failed: the launch ends. A supervisor that
        serves no restart (plem-launch --only=<part>: systemd restarts its unit) ends too
        once every component it runs has ended, failed or exited: nothing could start one
        again, and its unit would stay active with nothing in it."""
        if all(c.state in (State.FAILED, State.UNAVAILABLE, State.STOPPED, State.EXITED)
               or not c.enabled for c in self.components) and \
                any(c.state is State.FAILED for c in self.components):
            return True
        ours = [c for c in self.components if c.enabled and c.state is not State.UNAVAILABLE]
        return not self.publish_status and bool(ours) and \
            all(c.state in (State.FAILED, State.EXITED) for c in ours)

    def _poll_interval(self) -> float:
        """How long the loop sleeps unless woken: POLL while a component is on its way
        (starting, stopping, backing off), STEADY_POLL once every one has settled. A token
        that appears or vanishes (a process that exits loses its session, so its token, at
        once) and an operator's request wake it at once either way; a process that exits
        while its token stays is seen within STEADY_POLL, and so is a stop signal (the arm's
        stop runs in the signal handler itself; an Event set there could deadlock the loop
        waiting on it). (At 50 passes a second the idle supervisor cost 1.5 % of a core:
        issue 31.)"""
        if any(c.enabled and (c.pending is not None or c.state in _MOVING_STATES)
               for c in self.components):
            return POLL
        return STEADY_POLL

    def run(self, watchdog: Callable[[bool], None] | None = None) -> int:
        """Supervise until stop_event; returns the exit code."""
        bus = self.bus
        sub = bus.session.liveliness().declare_subscriber(
            bus.key(keys.ALIVE, component="*", instance="*"), self._on_token, history=True)
        restart = bus.serve(keys.SUPERVISOR_RESTART,
                            lambda req: self.request_restart(req.component), threaded=True) \
            if self.publish_status else None
        try:
            while not self.stop_event.is_set():
                self._apply_requests()
                now = time.monotonic()
                self._publish_due(now, self.step(now))
                if watchdog is not None:
                    watchdog(self.healthy)
                self._changed.wait(self._poll_interval())
                self._changed.clear()
                if self._nothing_left():
                    failed = [c for c in self.components if c.state is State.FAILED]
                    if not failed:  # every one exited by itself, cleanly (--only)
                        self.log("plem_launch", "INFO: every component exited; nothing "
                                                "restarts them here (systemd restarts units)")
                        break
                    self.log("plem_launch", "ERROR: no component is left running")
                    # every one a configuration error: restarting the launch (systemd's
                    # Restart=) cannot fix it either (RestartPreventExitStatus=78)
                    self.exit_code = ExitCode.CONFIG if all(
                        c.exit_code == ExitCode.CONFIG for c in failed) else 1
                    break
        finally:
            if restart is not None:
                restart.undeclare()
            while not self._requests.empty():  # nobody waits out a shutdown
                _comp, done, result = self._requests.get_nowait()
                result.append(m.Ack(ok=False, reason="the robot is shutting down"))
                done.set()
            self.shutdown()
            sub.undeclare()
        return int(self.exit_code)

    #: The components the robot cannot do without: while they run, the robot is healthy
    #: (systemd's watchdog is pinged) even when an optional one restarts or has failed.
    CORE = ("rt_driver", "controller_manager")

    @property
    def healthy(self) -> bool:
        """Ready once, and every enabled core component running. An optional component
        (planner, bridge, AI server) restarting or failed does not stop the pings (a slow
        one outlasting WatchdogSec had systemd restart the RT driver too); a core one does."""
        if self.ready:
            return True
        if not self._was_ready:
            return False
        core = [c for c in self.components if c.name in self.CORE and c.enabled
                and c.state is not State.UNAVAILABLE]
        return all(c.state is State.RUNNING for c in core)

    def _arm(self) -> ComponentProcess | None:
        """The component whose stop is the arm's: the RT driver."""
        return self.find(ARM)

    def stop_the_arm(self) -> None:
        """SIGINT to the RT driver, now: its category-1 stop (within the limits, then the
        brakes) begins before anything else stops. Safe from a signal handler: one
        kill(2), no lock, no wait."""
        arm = self._arm()
        proc = arm.proc if arm is not None else None
        if proc is None or arm.state not in (State.STARTING, State.RUNNING, State.STOPPING):
            return
        try:
            proc.send_signal(signal.SIGINT)
        except (ProcessLookupError, OSError):
            pass
        self._arm_stop_sent = time.monotonic()

    _arm_stop_sent = 0.0

    def shutdown(self) -> None:
        """Stop the arm first, then the rest at once, each with the one escalation (SIGINT,
        SIGTERM, SIGKILL, ``stop_timeout`` apart) on its own clock; the loop waits on none
        of them and publishes the status at its rate until the last process is gone."""
        now = time.monotonic()
        arm = self._arm()
        for comp in sorted(self.components, key=lambda c: c is not arm):
            # one component's trouble (no process yet, a signal that fails) never keeps
            # the others from stopping: each is handled on its own
            try:
                self._begin_shutdown(comp, now)
            except Exception as exc:
                self.exit_code = 1
                self.log("plem_launch", f"ERROR: stopping {comp.name}: "
                                        f"{type(exc).__name__}: {exc}")
        self.publish()
        self._next_status = time.monotonic() + 1.0
        while True:
            now = time.monotonic()
            changed = False
            for comp in self.components:
                changed |= self._advance_shutdown(comp, now)
            if not any(self._still_stopping(c) for c in self.components):
                break
            self._publish_due(now, changed)
            time.sleep(0.01)
        self._remove_a_killed_arms_segment()
        self.publish()

    def _remove_a_killed_arms_segment(self) -> None:
        """The segment of an RT driver that was killed (a SIGKILL skips its own removal),
        once its process is gone: removed when that process still owned it, never another
        driver's. (While the launch runs, the next driver reclaims it.)"""
        from plem_runtime.rt.shm import SHM_DIR, inspect_segment, segment_name

        arm = self._arm()
        if arm is None or arm.proc is None:
            return
        path = SHM_DIR / segment_name(self.plan.robot_name)
        try:
            found = inspect_segment(path)
            if found is None or found[0] != arm.proc.pid or found[2]:
                return
            path.unlink()
        except FileNotFoundError:
            return
        except OSError as exc:
            self.log("plem_launch", f"WARNING: could not remove {path}, left by the killed "
                                    f"RT driver: {exc}")
            return
        self.log("plem_launch", f"INFO: removed {path}, left by the killed RT driver")

    def _begin_shutdown(self, comp: ComponentProcess, now: float) -> None:
        if comp.failed_last and comp.state in (State.BACKOFF, State.STARTING):
            # down after a failure, and not back: the launch did not run as asked
            self.exit_code = 1
            self.log("plem_launch", f"ERROR: {comp.name} is down after a failure "
                                    f"({comp.reason}) as the launch stops")
        if comp.state is State.STARTING and comp.pending is not None and \
                self._cancel_spawn(comp):
            return  # STARTING -> STOPPED: not started; or its process stops as below
        if comp.state is State.BACKOFF:
            # BACKOFF -> STOPPED: the shutdown; nothing starts any more
            comp.transition(State.STOPPED, "shutdown", self.log)
        elif comp.state in (State.STARTING, State.RUNNING, State.STOPPING) and \
                comp.proc is None:
            # STARTING|RUNNING|STOPPING -> STOPPED: its spawn failed midway, nothing runs
            comp.transition(State.STOPPED, "shutdown (no process)", self.log)
        elif comp.state is State.STOPPING:
            # mid-restart, or stopping after a dependency: its escalation goes on from
            # where it is, and its exit is not the shutdown's
            comp.stopped_reason = "exit code {code} (shutdown)"
        elif comp.state in (State.STARTING, State.RUNNING):
            # the signal handler sent the arm its SIGINT already (stop_the_arm)
            sent = self._arm_stop_sent if comp is self._arm() and self._arm_stop_sent \
                else None
            comp.stop(now, "shutdown", "exit code {code}", self.log, counts=True,
                      sent_at=sent)

    def _advance_shutdown(self, comp: ComponentProcess, now: float) -> bool:
        """One step of one component's stop at the shutdown; True when it stopped."""
        if comp.state is not State.STOPPING:
            return False
        try:
            if not comp.advance_stop(now, self.log):
                return False
        except Exception as exc:  # (its process object broken): SIGKILL its group
            self.log("plem_launch", f"ERROR: stopping {comp.name}: "
                                    f"{type(exc).__name__}: {exc}; killing it")
            with contextlib.suppress(Exception):
                os.killpg(comp.proc.pid, signal.SIGKILL)
            comp.forced = True
            comp.stopped(-signal.SIGKILL, self.log)
        if comp.stop_counts and (comp.exit_code != 0 or comp.forced):
            self.exit_code = 1
        return True

    @staticmethod
    def _still_stopping(comp: ComponentProcess) -> bool:
        """Its stop goes on, or the process a failure SIGKILLed is not yet reaped (a broken
        process object counts as reaped: the shutdown ends)."""
        if comp.state is State.STOPPING:
            return True
        if comp.state not in (State.BACKOFF, State.FAILED, State.STOPPED, State.EXITED):
            return False
        try:
            return not comp.reap()
        except Exception:  # noqa: BLE001 - the shutdown must end
            return False

    # operator requests (plem/<robot>/supervisor/restart) ------------------------------------
    def request_restart(self, name: str, timeout: float = 30.0) -> m.Ack:
        """From a Zenoh thread: have the supervision loop restart ``name``; waits for it."""
        comp = next((c for c in self.components if c.name == name), None)
        if comp is None:
            return m.Ack(ok=False, reason=f"no component '{name}'; components: "
                                          f"{', '.join(c.name for c in self.components)}")
        if not comp.enabled or comp.state is State.UNAVAILABLE:
            return m.Ack(ok=False, reason=f"{name} is not part of this launch ({comp.reason})")
        done = threading.Event()
        result: list[m.Ack] = []
        self._requests.put((comp, done, result))
        self._changed.set()
        if not done.wait(timeout):
            return m.Ack(ok=False, reason="the supervisor did not answer in time")
        return result[0]

    def _apply_requests(self) -> None:
        while True:
            try:
                comp, done, result = self._requests.get_nowait()
            except queue.Empty:
                return
            result.append(self._restart(comp))
            done.set()

    def _restart(self, comp: ComponentProcess) -> m.Ack:
        """An operator's restart, as state and never a wait: the loop goes on supervising
        (and pinging the watchdog) while the process stops; then it starts again."""
        was = comp.state
        if was is State.STOPPING:
            return m.Ack(ok=True, reason=f"{comp.name} is already restarting"
                         if comp.reason == "restart requested" else
                         f"{comp.name} is stopping ({comp.reason}); it starts again once its "
                         "dependencies run")
        if comp.pending is not None:
            return m.Ack(ok=True, reason=f"{comp.name} is starting (its fork server has not "
                                         "answered yet)")
        if was in (State.STARTING, State.RUNNING):
            comp.stop(time.monotonic(), "restart requested", "exit code {code}; restarting",
                      self.log)
            self.publish()
        elif was in (State.BACKOFF, State.FAILED, State.EXITED):
            # BACKOFF|FAILED|EXITED -> STOPPED: an operator's restart; it starts once it may
            comp.transition(State.STOPPED, "restart requested", self.log)
        comp.restart_times.clear()  # an operator's restart starts the give-up count anew
        comp.restarts += 1
        return m.Ack(ok=True, reason=f"{comp.name} was {was.value}; it starts again once "
                                     "its dependencies run")
