"""The supervisor: turns a LaunchPlan into processes and keeps them up.

It hosts this host's Zenoh router, starts the plan's components in dependency order (each
after the enabled components its registry entry names in ``after``: by default rt_driver,
then controller_manager, then planner, bridge and ai_server), and counts a component ready
when its liveliness token ``plem/<robot>/alive/<component>`` appears.

Each component is an explicit state machine::

    stopped --start--> starting --token--> running --exit/hang--> backoff --delay--> starting
    starting|running --exit, policy spent--> failed;  any --shutdown--> stopping --> stopped
    unavailable: enabled, but this version has no such node (reported, never started)

Each component's restart policy (plem_runtime.launch.restart_policy) comes from the plan:
its entry in the integrated launcher (``bringup/plem_launch.py``: ``on-failure``, 5 restarts
in 60 s, back-off 0.5 s doubling to 8 s, 20 s to get ready) with a launch file's overrides.
A component that exits 78 (``ExitCode.CONFIG``: a user error a restart cannot fix, such as a
second RT driver for a robot that has one) fails at once, whatever its policy; when every
component that failed did so, the launch exits 78 too (systemd: RestartPreventExitStatus=78).
A launch stopped while a component is down after a failure (in its back-off, or restarting)
exits 1, never 0.

A crash of one component does not stop the others. The declared dependency: when rt_driver
dies, the controller manager's hardware interface sees it go (heartbeat) and holds; the
supervisor logs it and restarts the driver, and the controller manager re-attaches.

A hung component (SIGSTOP, a deadlock) loses its token when its Zenoh lease expires (1 s);
the supervisor then kills it and restarts it like a crash.

Each component is a fork of a pre-imported fork server (plem_runtime.launch.fork_server,
``fork_server:=true``, the default) made the supervisor's own child, or, with
``fork_server:=false`` or once its server is gone, a fresh ``python -P -m <node>``.

Shutdown (SIGINT/SIGTERM): the arm first. The signal handler itself sends SIGINT to the RT
driver (:meth:`Supervisor.stop_the_arm`), so its category-1 stop starts at once, whatever the
supervision loop is doing; then every other component gets SIGINT at the same time, and each
escalates on its own clock (SIGTERM after ``stop_timeout``, then SIGKILL) in one loop that
never waits on a single process. A busy or hung component delays nothing but its own exit.
The RT driver's ``stop_timeout`` covers its stop_time_bound. Children run in their own
process groups (a terminal's Ctrl-C reaches only the supervisor) and die with it if it is
killed (PR_SET_PDEATHSIG and a parent watch, see plem_runtime.launch.node_runtime).
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import importlib.util
import enum
import os
import queue
import re
import signal
import subprocess
import sys
import threading
import time
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, TextIO

from plem_runtime import secrets
from plem_runtime.bus import keys
from plem_runtime.bus import messages as m
from plem_runtime.bus.session import instance_id
from plem_runtime.plan import LaunchPlan
from plem_runtime.launch.fork_server import ForkedProcess, ForkServerError, ForkServers
from plem_runtime.launch.launch_folder import plan_file
from plem_runtime.errors import ExitCode
from plem_runtime.launch.restart_policy import (ARM, RestartPolicy, backoff_delay, plan_policy,
                                                restart_wanted)

ANSI_RE = re.compile(r"\x1b\[[0-9;]*[A-Za-z]")
#: A component's colour on a terminal: picked from its name, so it never changes.
PALETTE = ("\x1b[36m", "\x1b[32m", "\x1b[35m", "\x1b[34m", "\x1b[33m", "\x1b[31m", "\x1b[96m")


def colour(component: str) -> str:
    if component == "plem_launch":
        return "\x1b[1m"
    return PALETTE[zlib.crc32(component.encode()) % len(PALETTE)]


class State(enum.Enum):
    STOPPED = "stopped"
    STARTING = "starting"
    RUNNING = "running"
    BACKOFF = "backoff"
    STOPPING = "stopping"
    FAILED = "failed"
    UNAVAILABLE = "unavailable"


EDGES = {
    State.STOPPED: {State.STARTING, State.UNAVAILABLE},
    State.STARTING: {State.RUNNING, State.BACKOFF, State.FAILED, State.STOPPING, State.STOPPED},
    State.RUNNING: {State.BACKOFF, State.FAILED, State.STOPPING, State.STOPPED},
    State.BACKOFF: {State.STARTING, State.STOPPED, State.FAILED},
    State.STOPPING: {State.STOPPED, State.FAILED},
    State.FAILED: {State.STOPPED},
    State.UNAVAILABLE: set(),
}


class _Stopping(Exception):
    """A component's start given up because the launch is stopping."""


class TransitionError(RuntimeError):
    pass


@dataclass
class Component:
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
    #: an operator's restart in progress: the signal sent last (SIGINT, SIGTERM, SIGKILL)
    #: and when to send the next; the supervision loop advances it, never waits on it
    stop_signal: int = 0
    stop_deadline: float = 0.0
    forced: bool = False  # a signal had to follow SIGINT at the shutdown
    #: its last run ended in a failure, and it has not been running since (a launch that
    #: stops then is no success)
    failed_last: bool = False

    def transition(self, new: State, reason: str, log: Callable[[str, str], None]) -> None:
        if new not in EDGES[self.state]:
            raise TransitionError(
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


class LogPump(threading.Thread):
    """Copies a child's output line by line: prefixed (coloured on a terminal) to the
    supervisor's output, and plain to logs/<component>.log in the launch folder."""

    def __init__(self, name: str, stream: TextIO, out, logfile: Path | None) -> None:
        super().__init__(name=f"log-{name}", daemon=True)
        self.component, self.stream, self.out, self.logfile = name, stream, out, logfile

    def run(self) -> None:
        """Never stops before the stream ends: a pump that died would leave the child's pipe
        to fill and its writes (the RT loop's too) to block. Bytes that are not UTF-8 (a
        vendor plugin echoing a serial port) are replaced, and a line that cannot be
        written is counted and skipped."""
        try:  # private (0600): a component may print what it should not
            f = open(os.open(self.logfile, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o600), "a",
                     buffering=1, errors="replace") if self.logfile else None
        except OSError:
            f = None
        self.dropped = 0
        try:
            while True:
                try:
                    raw = self.stream.readline()
                except ValueError:
                    return  # the stream closed under us at shutdown
                except OSError:
                    return
                if not raw:
                    return
                line = raw.decode("utf-8", "replace") if isinstance(raw, bytes) else raw
                line = self.out.mask(line.rstrip("\n"))
                try:
                    if f is not None:
                        f.write(ANSI_RE.sub("", line) + "\n")
                    self.out(self.component, line)
                except Exception:  # noqa: BLE001 - the pump must outlive any one line
                    self.dropped += 1
        finally:
            if f is not None:
                f.close()


class Output:
    """The supervisor's own output: ``[component] line``, coloured on a terminal; under
    systemd (JOURNAL_STREAM or INVOCATION_ID) plain with syslog priority prefixes."""

    def __init__(self, stream=None) -> None:
        self.stream = stream or sys.stdout
        self.journal = bool(os.environ.get("JOURNAL_STREAM") or os.environ.get("INVOCATION_ID"))
        self.colour = not self.journal and hasattr(self.stream, "isatty") and \
            self.stream.isatty() and not os.environ.get("NO_COLOR")
        self.lock = threading.Lock()
        #: Masks the launch's secret values in every line (plem_runtime.secrets.Masker).
        self.mask: Callable[[str], str] = lambda line: line

    @staticmethod
    def priority(line: str) -> int:
        head = line.lstrip()[:16].upper()
        if head.startswith(("ERROR", "CRITICAL", "FATAL", "TRACEBACK")):
            return 3
        if head.startswith("WARNING"):
            return 4
        if head.startswith("DEBUG"):
            return 7
        return 6

    def __call__(self, component: str, line: str) -> None:
        line = self.mask(line)
        if self.journal:
            text = f"<{self.priority(line)}>[{component}] {ANSI_RE.sub('', line)}"
        elif self.colour:
            text = f"{colour(component)}[{component}]\x1b[0m {line}"
        else:
            text = f"[{component}] {ANSI_RE.sub('', line)}"
        with self.lock:
            try:
                self.stream.write(text + "\n")
                self.stream.flush()
            except (BrokenPipeError, ValueError):
                pass


class Supervisor:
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
        self.components: list[Component] = []
        # the plan's components, in start order, each with its policy from the plan (the
        # registry's, with the launch file's overrides); restart_mode overrides the mode
        # (never: under systemd, which restarts the unit itself)
        for cp in plan.components.values():
            policy = plan_policy(plan, cp.name)
            if restart_mode is not None:
                policy = dataclasses.replace(policy, mode=restart_mode)
            comp = Component(cp.name, policy, node=cp.node, after=tuple(cp.after),
                             enabled=cp.enabled, reason=cp.reason)
            if cp.enabled and importlib.util.find_spec(cp.node) is None:
                comp.transition(State.UNAVAILABLE, "not available in this version",
                                self._quiet)
            self.components.append(comp)
        self.alive: set[tuple[str, str]] = set()  # (component, instance) of every token
        self._requests: queue.Queue = queue.Queue()
        self._alive_lock = threading.Lock()
        self._changed = threading.Event()
        self.ready = False
        self.exit_code = 0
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

    def _has_token(self, comp: "Component") -> bool:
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
    def _spawn(self, comp: Component) -> None:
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
        # The child inherits this thread's signal mask (or the fork server's, which was
        # started the same way): SIGINT stays blocked until its stop
        # handlers exist (node_runtime.install_stop_handlers unblocks it). A Ctrl-C or a
        # shutdown right after the start waits, pending, and then stops the node through
        # them; it never lands as a KeyboardInterrupt in the interpreter's or an import's
        # start-up, where it printed a traceback, or was lost (seen: a planner that got
        # SIGINT while starting ran on until SIGTERM, 2 runs in 5).
        cwd = self.plan.launch_dir or str(self.plan_file.parent)
        comp.proc = None
        if self.forks is not None and self.forks.alive(comp.node):
            try:
                comp.proc = self.forks.spawn(comp.node, argv, env, cwd,
                                             timeout=comp.policy.ready_timeout,
                                             cancel=self.stop_event, secret_env=own_secrets)
            except ForkServerError as exc:
                if self.stop_event.is_set():
                    raise _Stopping(str(exc)) from None  # no fresh process to stop at once
                self.log("plem_launch", f"WARNING: {exc}; {comp.name} starts as a fresh "
                                        "process")
        elif self.forks is not None and comp.node not in self._fresh:
            self._fresh.add(comp.node)  # said once
            self.log("plem_launch", f"WARNING: the fork server for {comp.name} is gone; "
                                    f"{comp.name} starts as a fresh process from now on")
        if comp.proc is None:
            mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
            try:
                comp.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE,
                                             stderr=subprocess.STDOUT,
                                             stdin=subprocess.DEVNULL,
                                             env={**env, **own_secrets},
                                             start_new_session=True, cwd=cwd)
            finally:
                signal.pthread_sigmask(signal.SIG_SETMASK, mask)
        logdir = Path(self.plan.launch_dir) / "logs" if self.plan.launch_dir else None
        LogPump(comp.name, comp.proc.stdout, self.out,
                logdir / f"{comp.name}.log" if logdir else None).start()
        comp.started_at = time.monotonic()
        comp.exit_code = None
        comp.lost_token_at = 0.0

    def _start(self, comp: Component, reason: str) -> None:
        comp.transition(State.STARTING, reason, self.log)
        try:
            self._spawn(comp)
        except _Stopping as why:
            comp.proc = None
            comp.transition(State.STOPPED, f"not started: {why}", self.log)
            return
        self.log("plem_launch", f"INFO: {comp.name}: started, pid {comp.pid}")

    def _kill(self, comp: Component) -> None:
        if comp.proc is not None and comp.proc.poll() is None:
            try:
                os.killpg(comp.proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            comp.proc.wait()

    def _failure(self, comp: Component, why: str, now: float) -> None:
        """A start that failed, a crash or a hang: back off and restart, or give up."""
        self._kill(comp)
        policy = comp.policy
        while comp.restart_times and now - comp.restart_times[0] > policy.window:
            comp.restart_times.popleft()
        clean_exit = comp.exit_code == 0
        if comp.exit_code == ExitCode.CONFIG:  # what the user must fix: its error said once
            comp.failed_last = True
            self.exit_code = 1
            comp.transition(State.FAILED, f"{why}: a configuration error, which a restart "
                                          "cannot fix; not restarted", self.log)
            return
        if not restart_wanted(policy, comp.exit_code):
            if not clean_exit:
                self.exit_code = 1
            comp.transition(State.STOPPED if clean_exit else State.FAILED,
                            f"{why}; restart policy '{policy.mode}'", self.log)
            return
        if len(comp.restart_times) >= policy.max_restarts:
            comp.transition(State.FAILED, f"{why}; {policy.max_restarts} restarts within "
                                          f"{policy.window:g} s, giving up", self.log)
            self.exit_code = 1
            return
        comp.restart_times.append(now)
        comp.restarts += 1
        comp.failed_last = True
        delay = backoff_delay(policy, len(comp.restart_times))
        comp.retry_at = now + delay
        comp.transition(State.BACKOFF, f"{why}; restart {comp.restarts} in {delay:g} s",
                        self.log)
        if comp.name == "rt_driver":
            cm = self.find("controller_manager")
            if cm is not None and cm.state is State.RUNNING:
                self.log("plem_launch", "WARNING: rt_driver is down: controller_manager "
                                        "holds (its hardware interface lost the driver) until "
                                        "it is back")

    def get(self, name: str) -> Component:
        return next(c for c in self.components if c.name == name)

    def find(self, name: str) -> Component | None:
        return next((c for c in self.components if c.name == name), None)

    def _may_start(self, comp: Component) -> bool:
        """Dependency order (start:=ordered): each component waits for the enabled ones it
        starts after. start:=parallel: at once (each waits for what it needs itself)."""
        if self.plan.start == "parallel":
            return self._failed_dependency(comp) is None
        for dep in comp.after:
            d = self.get(dep)
            if d.enabled and d.state is not State.UNAVAILABLE and d.state is not State.RUNNING:
                return False
        return True

    def _failed_dependency(self, comp: Component, seen: frozenset = frozenset()) -> str | None:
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

    def _stop_dependents_of_failed(self) -> bool:
        """start:=parallel: what starts after a component that gave up stops too, as it would
        never have started one after another (a robot without its RT driver is no robot)."""
        changed = False
        if self.plan.start != "parallel":
            return changed
        for comp in self.components:
            if comp.state not in (State.STARTING, State.RUNNING, State.BACKOFF):
                continue
            dep = self._failed_dependency(comp)
            if dep is None:
                continue
            if comp.state is not State.BACKOFF:
                comp.transition(State.STOPPING, f"{dep} failed", self.log)
                self._stop_process(comp)
            comp.transition(State.STOPPED, f"{dep} failed: it starts after {dep}", self.log)
            changed = True
        return changed

    def step(self, now: float) -> bool:
        """One supervision pass; returns True when something changed. Nothing once the
        launch is stopping: shutdown() owns the processes then (an RT driver that exits
        after stop_the_arm is no failure to restart)."""
        if self.stop_event.is_set():
            return False
        changed = self._stop_dependents_of_failed()
        for comp in self.components:
            if comp.state is State.STOPPING and comp.stop_signal:
                changed |= self._advance_restart(comp, now)
                continue
            if not comp.enabled or comp.state in (State.UNAVAILABLE, State.FAILED,
                                                  State.STOPPING):
                continue
            if comp.state in (State.STOPPED, State.BACKOFF) and self.stop_event.is_set():
                continue  # stopping: nothing starts any more
            if comp.state is State.STOPPED:
                if self._may_start(comp):
                    self._start(comp, "dependencies running"
                                if comp.after and self.plan.start != "parallel" else "launch")
                    changed = True
                continue
            if comp.state is State.BACKOFF:
                if now >= comp.retry_at:
                    self._start(comp, "back-off elapsed")
                    changed = True
                continue
            code = comp.proc.poll()
            if code is not None:
                comp.exit_code = code
                what = f"exited with code {code}" if code >= 0 else \
                    f"killed by {signal_name(-code)}"
                self._failure(comp, what, now)
                changed = True
                continue
            token = self._has_token(comp)
            if comp.state is State.STARTING:
                if token:
                    comp.ready_at = now
                    comp.failed_last = False
                    comp.transition(State.RUNNING, f"token plem/{self.plan.robot_name}/alive/"
                                                   f"{comp.name} appeared after "
                                                   f"{now - comp.started_at:.2f} s", self.log)
                    changed = True
                elif now - comp.started_at > comp.policy.ready_timeout:
                    comp.exit_code = None
                    self._failure(comp, f"not ready after {comp.policy.ready_timeout:g} s", now)
                    changed = True
            elif comp.state is State.RUNNING and not token:
                if not comp.lost_token_at:
                    comp.lost_token_at = now
                elif now - comp.lost_token_at > 0.3:
                    comp.exit_code = None
                    self._failure(comp, "its liveliness token vanished while the process "
                                        "lives (hung?); killed", now)
                    changed = True
            elif token:
                comp.lost_token_at = 0.0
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

    def run(self, watchdog: Callable[[bool], None] | None = None) -> int:
        """Supervise until stop_event; returns the exit code."""
        bus = self.bus
        sub = bus.session.liveliness().declare_subscriber(
            bus.key(keys.ALIVE, component="*", instance="*"), self._on_token, history=True)
        restart = bus.serve(keys.SUPERVISOR_RESTART,
                            lambda req: self.request_restart(req.component), threaded=True) \
            if self.publish_status else None
        try:
            next_status = 0.0
            while not self.stop_event.is_set():
                self._apply_requests()
                now = time.monotonic()
                changed = self.step(now)
                if changed or now >= next_status:
                    self.publish()
                    next_status = now + 1.0
                if watchdog is not None:
                    watchdog(self.healthy)
                self._changed.wait(0.02)
                self._changed.clear()
                if all(c.state in (State.FAILED, State.UNAVAILABLE, State.STOPPED)
                       or not c.enabled for c in self.components) and \
                        any(c.state is State.FAILED for c in self.components):
                    self.log("plem_launch", "ERROR: no component is left running")
                    failed = [c for c in self.components if c.state is State.FAILED]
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

    def _arm(self) -> Component | None:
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
        """Stop the arm first, then the rest at once; each component escalates SIGINT,
        SIGTERM, SIGKILL on its own ``stop_timeout``, and the loop waits on none of them."""
        now = time.monotonic()
        arm = self._arm()
        order = sorted(self.components, key=lambda c: c is not arm)
        stopping: list[tuple[Component, bool]] = []  # (component, its exit code counts)
        for comp in order:
            # one component's trouble (no process yet, a signal that fails) never keeps
            # the others from stopping: each is handled on its own
            try:
                if comp.failed_last and comp.state in (State.BACKOFF, State.STARTING):
                    # down after a failure, and not back: the launch did not run as asked
                    self.exit_code = 1
                    self.log("plem_launch", f"ERROR: {comp.name} is down after a failure "
                                            f"({comp.reason}) as the launch stops")
                if comp.state is State.BACKOFF:
                    comp.transition(State.STOPPED, "shutdown", self.log)
                elif comp.state in (State.STARTING, State.RUNNING, State.STOPPING) and \
                        comp.proc is None:  # (its spawn failed midway): nothing runs
                    comp.transition(State.STOPPED, "shutdown (no process)", self.log)
                elif comp.state is State.STOPPING:  # mid-restart
                    stopping.append((comp, False))  # its escalation goes on from where it is
                elif comp.state in (State.STARTING, State.RUNNING):
                    comp.transition(State.STOPPING, "shutdown", self.log)
                    comp.forced = False
                    stopping.append((comp, True))
                    if comp is arm and self._arm_stop_sent:  # the handler sent SIGINT
                        comp.stop_signal = signal.SIGINT
                        comp.stop_deadline = self._arm_stop_sent + comp.policy.stop_timeout
                    else:
                        self._signal(comp, signal.SIGINT, now)
            except Exception as exc:
                self.exit_code = 1
                self.log("plem_launch", f"ERROR: stopping {comp.name}: "
                                        f"{type(exc).__name__}: {exc}")
        self.publish()
        next_status = time.monotonic() + 1.0
        while stopping:
            now = time.monotonic()
            for entry in list(stopping):
                comp, counts = entry
                try:
                    code = comp.proc.poll()
                    if code is None:
                        if now >= comp.stop_deadline:
                            nxt = signal.SIGTERM if comp.stop_signal == signal.SIGINT else \
                                signal.SIGKILL
                            self.log("plem_launch", f"WARNING: {comp.name} did not stop "
                                                    f"after {signal_name(comp.stop_signal)}")
                            comp.forced = True
                            self._signal(comp, nxt, now)
                        continue
                except Exception as exc:  # (its process object broken): SIGKILL its group
                    self.log("plem_launch", f"ERROR: stopping {comp.name}: "
                                            f"{type(exc).__name__}: {exc}; killing it")
                    with contextlib.suppress(Exception):
                        os.killpg(comp.proc.pid, signal.SIGKILL)
                    code = -signal.SIGKILL
                    comp.forced = True
                stopping.remove(entry)
                comp.exit_code = code
                comp.stop_signal = 0
                if counts and (code != 0 or comp.forced):
                    self.exit_code = 1
                comp.transition(State.STOPPED, f"exit code {code}" if counts else
                                f"exit code {code} (shutdown)", self.log)
            if now >= next_status:  # the status keeps its rate while things stop
                self.publish()
                next_status = now + 1.0
            if stopping:
                time.sleep(0.01)
        self.publish()

    def _stop_process(self, comp: Component) -> tuple[int, bool]:
        """SIGINT, then SIGTERM, then SIGKILL, ``stop_timeout`` apart; returns the exit code
        and whether a signal had to follow SIGINT."""
        proc = comp.proc
        forced = False
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
            if proc.poll() is not None:
                break
            try:
                os.killpg(proc.pid, sig) if sig is signal.SIGKILL else proc.send_signal(sig)
            except ProcessLookupError:
                break
            try:
                proc.wait(comp.policy.stop_timeout)
                break
            except subprocess.TimeoutExpired:
                self.log("plem_launch", f"WARNING: {comp.name} did not stop after {sig.name}")
                forced = True
        code = proc.wait()
        comp.exit_code = code
        return code, forced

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

    def _signal(self, comp: Component, sig: int, now: float) -> None:
        comp.stop_signal = sig
        comp.stop_deadline = now + comp.policy.stop_timeout
        try:
            if sig == signal.SIGKILL:
                os.killpg(comp.proc.pid, sig)
            else:
                comp.proc.send_signal(sig)
        except ProcessLookupError:
            pass

    def _advance_restart(self, comp: Component, now: float) -> bool:
        """One step of an operator's restart: stopped -> STOPPED (step() then starts it);
        still running past its deadline -> the next signal."""
        code = comp.proc.poll() if comp.proc is not None else 0
        if code is not None:
            comp.exit_code = code
            comp.stop_signal = 0
            comp.transition(State.STOPPED, f"exit code {code}; restarting", self.log)
            return True
        if now >= comp.stop_deadline:
            nxt = {signal.SIGINT: signal.SIGTERM, signal.SIGTERM: signal.SIGKILL}.get(
                comp.stop_signal, signal.SIGKILL)
            self.log("plem_launch", f"WARNING: {comp.name} did not stop after "
                                    f"{signal_name(comp.stop_signal)}")
            self._signal(comp, nxt, now)
        return False

    def _apply_requests(self) -> None:
        while True:
            try:
                comp, done, result = self._requests.get_nowait()
            except queue.Empty:
                return
            was = comp.state
            if was is State.STOPPING:
                result.append(m.Ack(ok=True, reason=f"{comp.name} is already restarting"))
                done.set()
                continue
            if was in (State.STARTING, State.RUNNING):
                # as state, not as a wait: the loop goes on supervising (and pinging the
                # watchdog) while the process stops; step() escalates and restarts it
                comp.transition(State.STOPPING, "restart requested", self.log)
                self._signal(comp, signal.SIGINT, time.monotonic())
                self.publish()
            elif was in (State.BACKOFF, State.FAILED):
                comp.transition(State.STOPPED, "restart requested", self.log)
            comp.restart_times.clear()  # an operator's restart starts the give-up count anew
            comp.restarts += 1
            result.append(m.Ack(ok=True, reason=f"{comp.name} was {was.value}; it starts again "
                                                "once its dependencies run"))
            done.set()
