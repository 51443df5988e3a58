"""What every component process shares: logging, signals, the parent's death, the plan.

A node's ``main(argv) -> int`` calls :func:`run_node` with a function that does the work;
it gets a :class:`NodeContext` with the plan, a stop event set by SIGINT/SIGTERM (or by the
supervisor's death), and the component's logger; what the work declares on the bus and its
periodic work are held by the scaffold of :mod:`plem_runtime.launch.node_scope`. User errors
print WHAT/WHY/HOW and exit 78 (``ExitCode.CONFIG``: a restart cannot fix them, so neither
the supervisor nor systemd restarts the component), or 1 when the error says a restart may
clear it (``PlemError.restart_heals``: the bus not reachable yet, a port in use); a crash
exits 1. The process exits with a meaningful code on every path.

Parent death: when started by ``plem-launch`` (``PLEM_SUPERVISOR_PID`` set), the node asks
the kernel for SIGTERM when its parent dies (``PR_SET_PDEATHSIG``) and also watches the
parent pid, so no node outlives a SIGKILLed supervisor.
"""

from __future__ import annotations

import argparse
import atexit
import contextlib
import ctypes
from plem_runtime.libc_handle import libc
import logging
import logging.handlers
import os
import queue
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from plem_runtime.errors import ExitCode, PlemError, format_block
from plem_runtime.plan import LaunchPlan, read_plan

_PR_SET_PDEATHSIG = 1


#: Seconds a node may take to shut down once asked before it is forced out (os._exit):
#: with its supervisor gone nobody would escalate to SIGKILL.
SHUTDOWN_GRACE = 10.0
#: s each last-resort cleanup of a forced exit may take before the exit goes on without it
LAST_RESORT_TIMEOUT = 0.5


@dataclass
class NodeContext:
    name: str
    plan: LaunchPlan
    stop: threading.Event
    log: logging.Logger
    params: dict = field(default_factory=dict)
    args: argparse.Namespace | None = None
    #: Last-resort cleanups (e.g. removing a shared-memory segment) run before a forced exit.
    last_resort: list = field(default_factory=list)
    #: s from the stop request to a forced exit; the RT driver's covers its category-1 stop
    #: (read while the guard waits: a node may extend it once its critical stop is done)
    shutdown_grace: float = 0.0  # 0: SHUTDOWN_GRACE


def _write_without_blocking(text: str) -> None:
    """The last words of a process whose stderr reader may have stopped reading: a full
    pipe must not keep it from exiting."""
    import fcntl

    try:
        fd = sys.stderr.fileno()
        flags = fcntl.fcntl(fd, fcntl.F_GETFL)
        fcntl.fcntl(fd, fcntl.F_SETFL, flags | os.O_NONBLOCK)
        os.write(fd, text.encode(errors="replace"))
    except (OSError, ValueError, AttributeError):
        pass


def _shutdown_guard(ctx: "NodeContext") -> None:
    """Once stop is set, force the process out (its last_resort first) if it has not exited
    within its shutdown_grace (SHUTDOWN_GRACE when it sets none). The grace is read as it
    waits: the RT driver's is shorter than the supervisor's SIGKILL until the brakes are
    on, and longer after."""
    def guard() -> None:
        ctx.stop.wait()
        start = time.monotonic()
        while True:
            grace = ctx.shutdown_grace or SHUTDOWN_GRACE
            left = start + grace - time.monotonic()
            if left <= 0:
                break
            time.sleep(min(left, 0.05))
        _write_without_blocking(f"ERROR: {ctx.name} did not shut down within "
                                f"{grace:g} s; forcing it out\n")
        for cleanup in ctx.last_resort:
            # each on a thread of its own, bounded: a cleanup may call into what hung (the
            # brakes go through the backend whose call never returned)
            worker = threading.Thread(target=_quietly, args=(cleanup,), daemon=True)
            worker.start()
            worker.join(LAST_RESORT_TIMEOUT)
        os._exit(1)

    threading.Thread(target=guard, name="shutdown-guard", daemon=True).start()
    _watch_signals(ctx.stop)


def _quietly(call: Callable[[], None]) -> None:
    try:
        call()
    except Exception:
        pass


def _watch_signals(stop: threading.Event) -> None:
    """SIGINT and SIGTERM set ``stop`` even while the main thread is blocked in C (a vendor
    call waiting on its own lock): Python runs its handlers only once the main thread is
    back in the interpreter, so the shutdown guard's clock would never start. The C-level
    handler writes each signal's number to the wakeup fd at once; a thread reads it. (An
    asyncio loop's add_signal_handler replaces the fd: the handlers alone then.)"""
    try:
        r, w = os.pipe()
        os.set_blocking(w, False)
        signal.set_wakeup_fd(w, warn_on_full_buffer=False)
    except (OSError, ValueError):  # not the main thread: the handlers alone
        return

    def watch() -> None:
        while True:
            try:
                data = os.read(r, 64)
            except OSError:
                return
            if not data:
                return
            if signal.SIGINT in data or signal.SIGTERM in data:
                stop.set()

    threading.Thread(target=watch, name="signal-watch", daemon=True).start()


def install_stop_handlers(stop: threading.Event,
                          first: Callable[[], None] | None = None) -> None:
    """SIGINT and SIGTERM set ``stop``, once. Python runs handlers in the main thread between
    bytecodes, so a second signal can arrive while the first handler is inside
    ``Event.set()`` holding its lock; calling set() again there deadlocks the process (seen
    when a supervisor's death delivered SIGTERM twice). The guard makes later signals
    no-ops. ``first`` runs in the handler before ``stop`` is set (the supervisor stops the
    arm there); it must not block."""
    fired = []

    def on_signal(signum, frame) -> None:
        if fired:
            return
        fired.append(signum)
        if first is not None:
            try:
                first()
            except Exception:  # the stop itself must still happen
                pass
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    # the supervisor starts components with SIGINT blocked, so that one sent during the
    # imports waits for these handlers (launch.supervisor, _spawn): now it may come
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})


class _DroppingQueueHandler(logging.handlers.QueueHandler):
    """Never blocks the thread that logs (the 1 kHz loop among them): a record goes into a
    bounded queue, or is dropped and counted when the queue is full."""

    def __init__(self, q: queue.Queue) -> None:
        super().__init__(q)
        self.dropped = 0

    def enqueue(self, record: logging.LogRecord) -> None:
        try:
            self.queue.put_nowait(record)
        except queue.Full:
            self.dropped += 1


#: Records waiting for the writer thread; beyond this many, new ones are dropped.
LOG_QUEUE_SIZE = 10_000


def setup_logging(name: str, level: str = "info") -> logging.Logger:
    """Log records are queued without blocking and written to stderr by a thread of their
    own. stderr is a pipe the supervisor drains: when that reader is slow or gone, only the
    writer thread waits, never the thread that logged (the RT loop's watchdog and mode lines
    blocked the loop before)."""
    global _LOG_LISTENER, _LOG_HANDLER
    stream = logging.StreamHandler(sys.stderr)
    stream.setFormatter(logging.Formatter("%(levelname)s: %(message)s"))
    _flush_logs()
    q: queue.Queue = queue.Queue(LOG_QUEUE_SIZE)
    _LOG_HANDLER = _DroppingQueueHandler(q)
    _LOG_LISTENER = _LogWriter(q, stream)
    _LOG_LISTENER.start()
    atexit.register(_flush_logs)
    root = logging.getLogger()
    root.handlers[:] = [_LOG_HANDLER]
    root.setLevel(getattr(logging, level.upper(), logging.INFO))
    return logging.getLogger(f"plem.{name}")


class _LogWriter(threading.Thread):
    """Writes the queued records. A daemon: when stderr's reader is gone and a write blocks
    for ever, the process can still exit (the flush at exit waits a bounded time)."""

    def __init__(self, q: queue.Queue, handler: logging.Handler) -> None:
        super().__init__(name="log-writer", daemon=True)
        self.queue, self.handler = q, handler

    def run(self) -> None:
        while True:
            record = self.queue.get()
            try:
                if record is None:
                    return
                self.handler.handle(record)
            except Exception:  # noqa: BLE001 - a record that cannot be written is lost
                pass
            finally:
                self.queue.task_done()

    def close(self, timeout: float) -> None:
        with contextlib.suppress(queue.Full):
            self.queue.put(None, timeout=timeout)
        self.join(timeout)


_LOG_LISTENER: _LogWriter | None = None
_LOG_HANDLER: _DroppingQueueHandler | None = None


def drain_logs(timeout: float = 1.0) -> None:
    """Wait (bounded) until the queued records are written: before text printed straight to
    stderr (an error block), so that the two keep their order."""
    handler = _LOG_HANDLER
    if handler is None or _LOG_LISTENER is None:
        return
    deadline = time.monotonic() + timeout
    while handler.queue.unfinished_tasks and time.monotonic() < deadline:
        time.sleep(0.005)


def _flush_logs() -> None:
    """At exit: write what is queued, and say how many records were dropped."""
    global _LOG_LISTENER
    listener, _LOG_LISTENER = _LOG_LISTENER, None
    if listener is None:
        return
    listener.close(timeout=2.0)
    if _LOG_HANDLER is not None and _LOG_HANDLER.dropped:
        with contextlib.suppress(OSError, ValueError):
            sys.stderr.write(f"WARNING: {_LOG_HANDLER.dropped} log records dropped (the "
                             "log reader was too slow)\n")
            sys.stderr.flush()


def _watch_parent(stop: threading.Event, parent: int) -> None:
    libc().prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
    if os.getppid() != parent:  # the parent died before prctl took effect
        stop.set()
        return

    def watch() -> None:
        while not stop.wait(0.2):
            if os.getppid() != parent:
                stop.set()

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def common_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--plan", help="launch plan (plan.json written by plem-launch)")
    parser.add_argument("--package", help="standalone: description package name or path")
    parser.add_argument("--robot", help="standalone: robot name (default: from the package)")
    parser.add_argument("--connect", action="append", default=[],
                        help="standalone: Zenoh router endpoint (repeatable)")
    parser.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                        help="standalone: a component parameter (YAML value)")
    parser.add_argument("--log-level", default=None)


def load_plan(args, component: str) -> LaunchPlan:
    if args.plan:
        return read_plan(Path(args.plan))
    from plem_runtime.launch.standalone import plan_for

    return plan_for(args.package or "wim_description", robot_name=args.robot,
                    connect=args.connect or None, component=component,
                    params=_parse_params(args.param))


def _parse_params(items: list[str]) -> dict:
    import yaml

    out = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep:
            raise PlemError(f"Bad --param '{item}'", what="--param NAME=VALUE",
                            why="no '=' in it", how="For example --param rate=500")
        out[name] = yaml.safe_load(value)
    return out


def run_node(name: str, argv: list[str] | None, work: Callable[[NodeContext], int],
             extra_args: Callable[[argparse.ArgumentParser], None] | None = None) -> int:
    from plem_runtime.bus.session import startup_mark

    startup_mark("main")
    parser = argparse.ArgumentParser(prog=f"plem-{name.replace('_', '-')}")
    common_arguments(parser)
    if extra_args:
        extra_args(parser)
    args = parser.parse_args(argv)
    stop = threading.Event()
    install_stop_handlers(stop)
    parent = os.environ.get("PLEM_SUPERVISOR_PID")
    if parent:
        _watch_parent(stop, int(parent))
    log = setup_logging(name, args.log_level or "info")
    try:
        plan = load_plan(args, name)
        if args.log_level is None:
            setup_logging(name, plan.log_level)
        ctx = NodeContext(name=name, plan=plan, stop=stop, log=log,
                          params=dict(plan.component(name).params), args=args)
        _shutdown_guard(ctx)
        return int(work(ctx))
    except PlemError as err:
        drain_logs()
        print(err.render(), file=sys.stderr, flush=True)
        return int(ExitCode.FAILURE if err.restart_heals else ExitCode.CONFIG)
    except KeyboardInterrupt:
        return 130
    except Exception as exc:
        log.exception("%s crashed", name)
        drain_logs()
        print(format_block("ERROR", f"{name} crashed", what=f"{name} to keep running",
                           why=f"{type(exc).__name__}: {exc}",
                           how="See the traceback above; report it as a bug"),
              file=sys.stderr, flush=True)
        return 1
