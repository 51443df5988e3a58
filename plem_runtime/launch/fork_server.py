"""A pre-imported fork server for the components (plem-launch's ``fork_server:=true``).

Each component is still a process of its own, running its node module as ``python -P -m
nodes.<name> --plan ...`` would. What changes is how it starts: instead of six fresh
interpreters each importing numpy, msgspec, zenoh and the library (0.1-0.4 s of CPU each,
all at once on a 2-core robot PC), one helper process imports them once, and forks a copy
per component (and per restart).

- It never opens Zenoh: a Zenoh runtime's threads do not survive a fork. Each child opens
  its own session, as a fresh process does. The server stays single-threaded (numpy's
  OpenBLAS gets one thread, so the components run BLAS single-threaded), so a fork copies
  no lock another thread holds; a server that has threads anyway (a module it preloaded
  started one) refuses to fork, and the supervisor starts that component fresh.
- It preloads :data:`BASE` and what the node modules import at their top level or name in
  ``STARTUP_IMPORTS`` (imported inside functions at every start), read from their source
  with ``ast``: it never imports a node (the library never does), and it imports nothing a
  fresh ``python -m`` would not. A module that fails to import is left for the child,
  which then fails as it would have. It reads the installed plugins once
  (:func:`plem_runtime.plugins.scan`), and its children look them up there.
- The components' server is forked from the RT driver's once :data:`BASE` is imported
  (:class:`ChainedServer`), and ends with it.
- The component is made a child of plem-launch: the server forks twice, and the supervisor
  is a child subreaper while it asks (PR_SET_CHILD_SUBREAPER), so the kernel reparents the
  component to it when the middle process exits. Its pid, process group (its own, as with
  ``start_new_session``), exit status (``os.waitpid``), parent-death signal and parent watch
  are what they are under ``subprocess.Popen``: see :class:`ForkedProcess`.
- The child's stdout and stderr are the pipe the supervisor made (passed over the socket,
  SCM_RIGHTS), stdin is /dev/null, its environment and working folder are the supervisor's
  choice, SIGINT stays blocked until run_node's handlers exist (as the supervisor spawns),
  and its command line reads ``python -P -m nodes.<name> --plan ...`` (setproctitle), so
  ``ps``, ``pgrep -f`` and ``systemctl status`` show which component it is.
- Children share the server's hash seed (PYTHONHASHSEED): one random seed per launch, not
  per process.
- Secrets (plem_runtime.secrets) never pass through a server. It starts without any variable
  named like a secret, and a component's own secret variables come in a second pipe, which
  the server hands to the child unread: the server's memory, which every later fork copies,
  never holds one, and neither does the environment ``/proc/<pid>/environ`` shows for a
  forked child (the server's, as it was when the server started).

Protocol (a SOCK_SEQPACKET socket pair, one message each way per spawn): the supervisor
sends JSON ``{"node", "argv", "env", "cwd"}`` with the pipe's write end (and the secrets'
read end, when the component has secret variables); the server answers ``{"pid": N}`` or
``{"error": "..."}``, in the order of the requests: several may be outstanding, and the
supervisor sends one (:meth:`ForkServer.request`) and looks for its answer without waiting
(:meth:`ForkServer.poll`). The server exits when the supervisor closes its end, or with it
(PR_SET_PDEATHSIG; the components' server, with the RT driver's, which forked it).
"""

from __future__ import annotations

import ast
import collections
import contextlib
import ctypes
from plem_runtime.libc_handle import libc
import gc
import importlib
import importlib.util
import json
import os
import select
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass

from plem_runtime import plugins
from plem_runtime.secrets import looks_secret
from plem_runtime.errors import RuntimeFault

_PR_SET_PDEATHSIG = 1
_PR_SET_NAME = 15
_PR_SET_CHILD_SUBREAPER = 36
#: Imported at once, while plem-launch still imports and checks: what every component
#: imports (zenoh's import is fork-safe; a session is not, and only children open one).
#: Not numpy: the RT driver does without it.
BASE = ("zenoh", "msgspec", "yaml", "plem_runtime.launch.node_runtime",
        "plem_runtime.bus.session", "importlib.metadata")
#: Imported at once too by the other components' server: what all of them but the RT
#: driver import (the trajectories, the planner's model, the AI server's observations).
SHARED = ("numpy",)
#: The largest request: the environment is most of it.
MAX_MESSAGE = 1 << 20


def _libc():
    return libc()


def top_level_imports(module: str) -> list[str]:
    """The absolute imports at the top level of ``module``'s source, and the modules its
    ``STARTUP_IMPORTS`` tuple names (what it imports inside functions at every start: a
    node's lazy imports, which each child imported again), without importing it (nor a
    node: ``nodes.*`` are left out)."""
    spec = importlib.util.find_spec(module)
    if spec is None or not spec.origin or not spec.origin.endswith(".py"):
        return []
    with open(spec.origin, encoding="utf-8") as f:
        tree = ast.parse(f.read(), spec.origin)
    found: list[str] = []
    for stmt in tree.body:
        if isinstance(stmt, ast.Import):
            found += [a.name for a in stmt.names]
        elif isinstance(stmt, ast.ImportFrom) and stmt.level == 0 and stmt.module:
            found.append(stmt.module)
        elif isinstance(stmt, (ast.Assign, ast.AnnAssign)) and stmt.value is not None and any(
                isinstance(t, ast.Name) and t.id == "STARTUP_IMPORTS"
                for t in (stmt.targets if isinstance(stmt, ast.Assign) else [stmt.target])):
            named = ast.literal_eval(stmt.value)
            found += [named] if isinstance(named, str) else [str(m) for m in named]
    return [m for m in found if m != "__future__" and m.split(".")[0] != "nodes"]


def starts_components(argv: list[str]) -> bool:
    """From plem-launch's arguments, before they are parsed: will it start components (not
    --help, --version, --print, nor one component alone with --only=)? fork_server:=false
    is known only once they are parsed, and closes the server again."""
    return not any(a in ("--help", "--version", "--print") or a.startswith("--only=")
                   for a in argv)


def preload(modules: tuple[str, ...] = (), nodes: list[str] = ()) -> list[str]:
    """Import ``modules`` and the nodes' top-level imports; returns the ones that failed
    (each child then fails, or not, as a fresh process would)."""
    failed = []
    names = list(modules)
    for node in nodes:
        try:
            names += top_level_imports(node)
        except (ImportError, OSError, SyntaxError, ValueError) as exc:
            failed.append(f"{node} ({type(exc).__name__}: {exc})")
    for name in dict.fromkeys(names):
        try:
            importlib.import_module(name)
        except Exception as exc:  # noqa: BLE001 - the child reports it the usual way
            failed.append(f"{name} ({type(exc).__name__}: {exc})")
    return failed


# the server side ---------------------------------------------------------------------------
def serve(sock: socket.socket) -> dict | None:
    """Answer spawn requests until the supervisor closes the socket (returns None). Returns
    the request in a forked child, which then runs it (:func:`run_child`)."""
    while True:
        try:
            data, fds, _flags, _addr = socket.recv_fds(sock, MAX_MESSAGE, 2)
        except (ConnectionError, OSError):
            return None
        if not data:
            for fd in fds:
                os.close(fd)
            return None
        try:
            job = json.loads(data)
            if "preload" in job and not fds:
                t0 = time.monotonic()
                failed = preload(nodes=job["preload"])
                _report(job["preload"], failed, t0)
                continue
            if len(fds) not in (1, 2):
                raise ValueError(f"{len(fds)} file descriptors with the request, not 1 or 2")
            job["fd"] = fds[0]
            job["secrets_fd"] = fds[1] if len(fds) == 2 else None  # never read here
        except ValueError as exc:
            for fd in fds:
                os.close(fd)
            sock.send(json.dumps({"error": f"bad request: {exc}"}).encode())
            continue
        threads = len(os.listdir("/proc/self/task"))
        if threads > 1:  # a preloaded module started one: a fork could inherit a held lock
            for fd in fds:
                os.close(fd)
            sock.send(json.dumps({"error": f"the fork server has {threads} threads (a "
                                           "preloaded module started them), and forking "
                                           "it is unsafe"}).encode())
            continue
        try:
            pid = _fork_twice(job)
        except OSError as exc:
            for fd in fds:
                os.close(fd)
            sock.send(json.dumps({"error": f"fork failed: {exc}"}).encode())
            continue
        if pid == 0:  # the component, on its way out of the loop
            return job
        for fd in fds:
            os.close(fd)
        sock.send(json.dumps({"pid": pid}).encode())


def _fork_twice(job: dict) -> int:
    """Fork the component through a middle process that exits at once, so that it is
    reparented to the subreaper (the supervisor). Returns its pid in the server, 0 in it."""
    # what the server holds moves to the permanent generation: a child's collections never
    # walk it (nor write its objects' headers, which would copy the shared pages)
    gc.freeze()
    pid_r, pid_w = os.pipe()
    go_r, go_w = os.pipe()
    middle = os.fork()
    if middle == 0:
        if _middle(pid_r, pid_w, go_r, go_w) == 0:
            return 0  # the component
        os._exit(0)
    os.close(pid_w)
    os.close(go_r)
    try:
        os.waitpid(middle, 0)
        raw = os.read(pid_r, 32)
    finally:
        os.close(pid_r)
    if not raw:
        os.close(go_w)
        raise OSError("the middle process could not fork the component")
    os.write(go_w, b"g")  # the middle process is reaped: the component is the supervisor's
    os.close(go_w)
    return int(raw)


def _middle(pid_r: int, pid_w: int, go_r: int, go_w: int) -> int:
    """The middle process: fork the component, say its pid, and (the caller) exit. Returns 0
    in the component, which waits until the server says it has been reparented."""
    try:
        os.close(pid_r)
        os.close(go_w)
        child = os.fork()
        if child == 0:
            os.close(pid_w)
            os.read(go_r, 1)  # b"g", or nothing if the server died: go on either way
            os.close(go_r)
            return 0
        os.write(pid_w, str(child).encode())
    except BaseException:  # noqa: BLE001 - the middle process only ever exits
        os._exit(1)
    return child


def run_child(job: dict, sock: socket.socket) -> None:
    """In the forked component: become what ``python -P -m <node> <argv>`` would be, and run
    the node module as __main__ (its SystemExit ends the process the usual way)."""
    sock.close()
    fd = job["fd"]
    os.dup2(fd, 1)
    os.dup2(fd, 2)
    os.close(fd)
    null = os.open(os.devnull, os.O_RDONLY)
    os.dup2(null, 0)
    os.close(null)
    os.setsid()  # its own session and process group, as start_new_session=True
    os.chdir(job["cwd"])
    os.environ.clear()
    os.environ.update(job["env"])
    if job.get("secrets_fd") is not None:
        with os.fdopen(job["secrets_fd"], "rb") as secrets:
            os.environ.update(json.loads(secrets.read() or b"{}"))
    node, argv = job["node"], list(job["argv"])
    title = " ".join([sys.executable, "-P", "-m", node, *argv])
    if "setproctitle" in sys.modules:
        sys.modules["setproctitle"].setproctitle(title)
    _libc().prctl(_PR_SET_NAME, ctypes.c_char_p(node.rsplit(".", 1)[-1][:15].encode()),
                  0, 0, 0)
    import runpy

    spec = importlib.util.find_spec(node)
    sys.argv = [spec.origin if spec is not None and spec.origin else node, *argv]
    try:
        runpy.run_module(node, run_name="__main__", alter_sys=True)
        code = 0
    except SystemExit as exc:
        code = _exit_code(exc.code)
    except BaseException:  # noqa: BLE001 - as the interpreter would: the traceback, exit 1
        import traceback

        traceback.print_exc()
        code = 1
    _exit(code)


def _exit_code(code) -> int:
    if code is None:
        return 0
    if isinstance(code, int):
        return code & 0xFF
    print(code, file=sys.stderr)
    return 1


def _exit(code: int) -> None:
    """End the component as the interpreter would (its other non-daemon threads joined, the
    atexit functions run, the standard streams flushed), but without freeing the server's
    modules object by object: those pages are shared with the server, and freeing them
    copied them (each component took 60-110 ms to exit, against 5-50 ms as a fresh
    process)."""
    import atexit
    import threading

    for thread in threading.enumerate():
        if thread is not threading.current_thread() and not thread.daemon:
            thread.join()
    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError, AttributeError):
            pass
    os._exit(code)


def _report(nodes: list[str], failed: list[str], t0: float) -> None:
    for what in failed:
        print(f"WARNING: fork server: cannot preload {what}; the component imports it "
              "itself", file=sys.stderr, flush=True)
    names = ", ".join(n.rsplit(".", 1)[-1] for n in nodes) or "nothing"
    print(f"INFO: fork server for {names}: {len(sys.modules)} modules imported (the last "
          f"in {time.monotonic() - t0:.2f} s)", file=sys.stderr, flush=True)


def main() -> int:
    _libc().prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
    sock = socket.socket(fileno=int(os.environ.pop("PLEM_FORK_SERVER_FD")))
    os.set_inheritable(sock.fileno(), False)
    try:  # here, with the server's own environment: it finds the command line's memory
        import setproctitle

        setproctitle.getproctitle()
    except ImportError:
        pass
    for what in preload(tuple(sys.argv[1:]) or BASE):
        print(f"WARNING: fork server: cannot preload {what}", file=sys.stderr, flush=True)
    chain = os.environ.pop("PLEM_FORK_SERVER_NEXT", None)
    next_pid = 0
    if chain:
        sock, next_pid = _start_next(sock, json.loads(chain))
    try:  # every child's plugin lookups read it (each scanned for 10-20 ms)
        plugins.scan()
    except Exception:  # noqa: BLE001 - (a broken package's metadata: each child reads it
        pass           # itself, and says what is wrong as a fresh process would)
    job = serve(sock)  # freezes what it imported before each fork (see _fork_twice)
    if job is None:
        if next_pid:  # (reaped if it is gone already; else it ends with this one)
            with contextlib.suppress(ChildProcessError):
                os.waitpid(next_pid, os.WNOHANG)
        return 0
    run_child(job, sock)
    return 0


def _start_next(sock: socket.socket, spec: dict) -> tuple[socket.socket, int]:
    """Fork the next server (ForkServer ``then``) from this one, once :data:`BASE` is
    imported: it serves ``spec["fd"]``, writes to ``spec["stdout"]`` and imports
    ``spec["preload"]`` next. Its pid goes to plem-launch through ``spec["pid"]`` (nothing:
    it could not be forked, and its components start fresh). Returns, in each process, the
    socket it serves and, in this one, the next server's pid."""
    fd, out, pid_w = spec["fd"], spec["stdout"], spec["pid"]
    sys.stdout.flush()
    sys.stderr.flush()
    pid = -1
    parent = os.getpid()
    if len(os.listdir("/proc/self/task")) == 1:  # (a fork with threads could copy a lock)
        with contextlib.suppress(OSError):
            pid = os.fork()
    if pid == 0:  # the next server
        # it ends with this one (whose own parent-death signal is plem-launch's): its
        # children would be nobody's (init's, not plem-launch's), and a plem-launch killed
        # while it imports would leave it running
        _libc().prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
        if os.getppid() != parent:  # (gone before the signal was asked for)
            os._exit(0)
        sock.close()
        os.close(pid_w)
        os.setsid()  # its own group: a kill of this server's spares it, and its own kills
        os.dup2(out, 1)  # its middle processes only
        os.dup2(out, 2)
        os.close(out)
        if "setproctitle" in sys.modules:
            title = sys.modules["setproctitle"].getproctitle()
            sys.modules["setproctitle"].setproctitle(" ".join([title, *spec["preload"]]))
        for what in preload(tuple(spec["preload"])):
            print(f"WARNING: fork server: cannot preload {what}", file=sys.stderr, flush=True)
        return socket.socket(fileno=fd), 0
    pid = max(pid, 0)
    os.close(fd)
    os.close(out)
    with contextlib.suppress(OSError):
        os.write(pid_w, str(pid).encode() if pid else b"")
    os.close(pid_w)
    return sock, pid


# the supervisor side -----------------------------------------------------------------------
class ForkServerError(RuntimeFault, OSError):
    """The server is gone or refused: the supervisor starts components itself again."""


def _secrets_pipe(secret_env: dict) -> int:
    """The read end of a pipe that holds ``secret_env`` (JSON) and is closed for writing."""
    data = json.dumps(secret_env).encode()
    if len(data) > select.PIPE_BUF:  # more than one write that cannot block
        raise ForkServerError(f"{len(data)} bytes of secret variables, more than a pipe takes "
                              "at once")
    r, w = os.pipe()
    try:
        os.write(w, data)
    finally:
        os.close(w)
    return r


_subreaper_holds = 0


def _subreaper(libc, delta: int) -> None:
    """This process is a child subreaper (PR_SET_CHILD_SUBREAPER) only while a spawn is
    outstanding on either server (the component is reparented to it as the server's middle
    process exits): a component's own orphans go to init, as under Popen."""
    global _subreaper_holds
    before = _subreaper_holds
    _subreaper_holds = max(0, before + delta)
    if (before == 0) != (_subreaper_holds == 0):
        libc.prctl(_PR_SET_CHILD_SUBREAPER, 1 if _subreaper_holds else 0, 0, 0, 0)


@dataclass(eq=False)
class PendingSpawn:
    """A spawn request sent to a fork server and not yet answered: the component's pipe
    (``r``: the supervisor's read end; ``w``: the write end the server got a copy of), the
    secrets' pipe, and when it is given up (``deadline``). Its fds are closed on every path
    (:meth:`ForkServer.poll`, :meth:`ForkServer.cancel`)."""

    node: str
    argv: list[str]
    r: int
    w: int
    secrets: int | None
    timeout: float
    deadline: float
    reply: dict | None = None
    done: bool = False
    server: "ForkServer | None" = None


class ForkedProcess:
    """A component started by the fork server, with the part of ``subprocess.Popen`` the
    supervisor uses: it is this process's child (reparented), so waitpid works as for a
    Popen child, and the pid cannot be reused before it is reaped here."""

    def __init__(self, pid: int, stdout, args: list[str]) -> None:
        self.pid, self.stdout, self.args = pid, stdout, args
        self.returncode: int | None = None

    def poll(self) -> int | None:
        if self.returncode is None:
            try:
                pid, status = os.waitpid(self.pid, os.WNOHANG)
            except ChildProcessError:  # reaped elsewhere: its status is lost
                self.returncode = 255
                return self.returncode
            if pid:
                self.returncode = os.waitstatus_to_exitcode(status)
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        deadline = None if timeout is None else time.monotonic() + timeout
        delay = 0.0005
        while self.poll() is None:
            if deadline is not None and time.monotonic() >= deadline:
                raise subprocess.TimeoutExpired(self.args, timeout)
            time.sleep(delay)
            delay = min(delay * 2, 0.01)
        return self.returncode

    def send_signal(self, sig: int) -> None:
        if self.poll() is None:
            os.kill(self.pid, sig)


class ChainedServer:
    """The part of ``subprocess.Popen`` a ForkServer uses, for a server forked by another
    (ForkServer ``then``): not this process's child, it is known by the pid its parent
    sends once it has forked it (nothing: it could not) and watched through a pidfd. It
    ends with its parent (its parent-death signal): a parent that is gone counts as its
    end too, and the components start fresh, as with any server gone. While its parent
    lives its pid cannot be reused (the parent reaps it only as it exits itself), so a
    pidfd opened then, or a process-group kill sent while the pidfd says it runs, reaches
    it and nothing else. Its exit status is its parent's to reap: an exit is 0 here, and a
    server that never came is 255."""

    def __init__(self, pid_r: int, parent: subprocess.Popen) -> None:
        self._pid_r: int | None = pid_r
        self._pidfd: int | None = None
        self.parent = parent
        self._pid: int | None = None
        self.returncode: int | None = None

    @property
    def pid(self) -> int | None:
        """Its pid, once its parent sent it (None before, and if it never came)."""
        self._learn()
        return self._pid

    def _learn(self, timeout: float = 0.0) -> None:
        """Read the pid once its parent sent it (waits up to ``timeout``)."""
        if self._pid_r is None or not select.select([self._pid_r], [], [], timeout)[0]:
            return
        data = os.read(self._pid_r, 32)
        os.close(self._pid_r)
        self._pid_r = None
        try:
            self._pid = int(data)
            self._pidfd = os.pidfd_open(self._pid)
        except (ValueError, OSError):  # not forked, or gone already
            self.returncode = 255
            return
        if self.parent.poll() is not None:  # the pid may have been reaped and reused
            self._gone()

    def _gone(self) -> None:
        """It has exited, or its parent has (and it ends with it): reaped here when it was
        reparented to this process (a subreaper while a spawn is outstanding)."""
        if self.returncode is None:
            self.returncode = 255 if self.parent.poll() is not None else 0
        if self._pidfd is not None:
            if select.select([self._pidfd], [], [], 0)[0]:
                with contextlib.suppress(OSError):
                    os.waitid(os.P_PIDFD, self._pidfd, os.WEXITED | os.WNOHANG)
            else:  # its parent is gone and it runs on: it ends now
                with contextlib.suppress(OSError):
                    signal.pidfd_send_signal(self._pidfd, signal.SIGKILL)

    def poll(self) -> int | None:
        self._learn()
        if self.returncode is None and (
                self.parent.poll() is not None or
                (self._pidfd is not None and select.select([self._pidfd], [], [], 0)[0])):
            self._gone()
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        deadline = None if timeout is None else time.monotonic() + timeout

        def left() -> float | None:
            return None if deadline is None else max(0.0, deadline - time.monotonic())
        if self._pid is None:
            self._learn(left())  # (its parent's end closed: the pipe says so)
        if self.returncode is None and self._pidfd is not None:
            select.select([self._pidfd], [], [], left())
        if self.poll() is None:
            raise subprocess.TimeoutExpired("fork server", timeout)
        return self.returncode

    def kill(self) -> None:
        """SIGKILL it; before its parent forked it, the parent (which hangs in its imports,
        or it would have forked it by now), so that it never comes."""
        if self.poll() is not None:
            return
        if self._pidfd is None:
            self.parent.kill()
            self.parent.wait()  # (reaped: its pipe's end closes a moment before it is gone)
        else:
            with contextlib.suppress(ProcessLookupError):
                signal.pidfd_send_signal(self._pidfd, signal.SIGKILL)

    def release(self) -> None:
        """Close its pipe and pidfd (it has exited, or is let go)."""
        for fd in (self._pid_r, self._pidfd):
            if fd is not None:
                os.close(fd)
        self._pid_r = self._pidfd = None


class ForkServers:
    """The two servers plem-launch starts. The RT loop's component (``realtime="loop"``)
    locks all its memory, so its server preloads only its own imports: forked from the one
    server of every component's imports, it locked 190 MB against 110 MB as a fresh
    process, and took 120 ms to do it. The other components share the second server, which
    the first forks once it has imported :data:`BASE` (ForkServer ``then``)."""

    def __init__(self) -> None:
        self.lean = ForkServer(BASE, then=SHARED)
        self.full = self.lean.next
        self._route: dict[str, ForkServer] = {}

    def preload(self, components) -> None:
        """Tell each server what to import: ``components`` are launch_file.Component."""
        for c in components:
            if c.node:
                self._route[c.node] = self.lean if c.realtime == "loop" else self.full
        for server in (self.lean, self.full):
            server.preload([n for n, s in self._route.items() if s is server])

    @property
    def outputs(self) -> list:
        return [self.lean.stdout, self.full.stdout]

    def alive(self, node: str) -> bool:
        return self._route.get(node, self.full).alive

    def spawn(self, node: str, argv: list[str], env: dict, cwd: str, timeout: float,
              cancel=None, secret_env: dict | None = None) -> ForkedProcess:
        return self._route.get(node, self.full).spawn(node, argv, env, cwd, timeout, cancel,
                                                      secret_env)

    def request(self, node: str, argv: list[str], env: dict, cwd: str, timeout: float,
                secret_env: dict | None = None) -> PendingSpawn:
        """Send a spawn request to ``node``'s server (ForkServer.request): never waits."""
        return self._route.get(node, self.full).request(node, argv, env, cwd, timeout,
                                                        secret_env)

    @staticmethod
    def poll(pending: PendingSpawn, cancel=None) -> ForkedProcess | None:
        return pending.server.poll(pending, cancel)

    @staticmethod
    def cancel(pending: PendingSpawn) -> ForkedProcess | None:
        return pending.server.cancel(pending)

    def close(self, wait: float | None = None) -> None:
        self.full.close(wait)
        self.lean.close(wait)


class ForkServer:
    """plem-launch's handle on one server process, which imports ``base`` at once. With
    ``then``, a second server is forked from it once ``base`` is imported, and imports
    ``then`` next (:attr:`next`, a ForkServer too): the two share the interpreter's start
    and ``base``'s imports (30 and 90 ms of CPU when each did its own, beside plem-launch's
    own imports on 2 cores)."""

    def __init__(self, base: tuple[str, ...] = BASE, then: tuple[str, ...] | None = None,
                 ) -> None:
        ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        # no secret: the children's environments come with each request (see the docstring)
        env = {k: v for k, v in os.environ.items() if not looks_secret(k)}
        env["PLEM_FORK_SERVER_FD"] = str(theirs.fileno())
        env.pop("PLEM_FORK_SERVER_NEXT", None)  # (only ever ours, below)
        # numpy's OpenBLAS with one thread, whatever the environment says: a server with
        # threads refuses to fork (serve); the components then run BLAS single-threaded
        env["OPENBLAS_NUM_THREADS"] = "1"
        env.pop("NOTIFY_SOCKET", None)
        theirs_next: list[int] = []
        if then is not None:  # the next server's socket, output and pid pipe
            next_ours, next_theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
            out_r, out_w = os.pipe()
            pid_r, pid_w = os.pipe()
            theirs_next = [next_theirs.detach(), out_w, pid_w]
            env["PLEM_FORK_SERVER_NEXT"] = json.dumps(
                {"fd": theirs_next[0], "stdout": out_w, "pid": pid_w, "preload": list(then)})
        mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
        try:  # SIGINT stays blocked in the server and so in every child (see _spawn)
            proc = subprocess.Popen(
                [sys.executable, "-P", "-m", "plem_runtime.launch.fork_server", *base],
                pass_fds=(theirs.fileno(), *theirs_next), env=env, stdin=subprocess.DEVNULL,
                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True)
        except BaseException:
            if then is not None:
                next_ours.close()
                for fd in (out_r, pid_r):
                    os.close(fd)
            raise
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, mask)
            theirs.close()
            for fd in theirs_next:
                os.close(fd)
        self._serve(ours, proc, proc.stdout)
        #: the server forked from this one (``then``), or None
        self.next: ForkServer | None = None
        if then is not None:
            self.next = ForkServer.__new__(ForkServer)
            self.next._serve(next_ours, ChainedServer(pid_r, proc), os.fdopen(out_r, "rb"))
            self.next.next = None

    def _serve(self, sock: socket.socket, proc, stdout) -> None:
        self._libc = _libc()
        self.proc = proc
        self.sock = sock
        self.sock.setblocking(False)  # a request never waits (a full socket: the fallback)
        self.stdout = stdout
        self.used = False  # it has forked a component
        #: the requests sent and not yet answered or given up, oldest first
        self._queue: collections.deque[PendingSpawn] = collections.deque()

    def preload(self, nodes: list[str]) -> None:
        """Have the server import what these node modules import (it does so before it
        answers the first spawn)."""
        if self.sock is None:
            return
        try:
            self.sock.send(json.dumps({"preload": nodes}).encode())
        except OSError:
            self.close()

    @property
    def alive(self) -> bool:
        return self.sock is not None and self.proc.poll() is None

    def spawn(self, node: str, argv: list[str], env: dict, cwd: str, timeout: float,
              cancel=None, secret_env: dict | None = None) -> ForkedProcess:
        """:meth:`request` and :meth:`poll` until the answer: blocks up to ``timeout``
        (the supervisor never calls it: its loop polls, waiting on nothing)."""
        pending = self.request(node, argv, env, cwd, timeout, secret_env)
        while True:
            proc = self.poll(pending, cancel)
            if proc is not None:
                return proc
            if self.sock is not None:
                select.select([self.sock], [], [], 0.1)

    def request(self, node: str, argv: list[str], env: dict, cwd: str, timeout: float,
                secret_env: dict | None = None) -> PendingSpawn:
        """Ask the server to start ``node`` with ``argv`` in ``cwd``, with ``env`` and its
        own ``secret_env`` (in a pipe of their own, which the server never reads), and
        return at once: :meth:`poll` gets the answer. Several requests may be outstanding:
        the server answers them in order, and their answers are matched in order (FIFO).
        Raises ForkServerError when the server is gone (the caller starts the component
        with Popen instead)."""
        if not self.alive:
            raise ForkServerError("the fork server is not running")
        secrets = _secrets_pipe(secret_env) if secret_env else None
        r, w = os.pipe()
        pending = PendingSpawn(node, list(argv), r, w, secrets, timeout,
                               time.monotonic() + timeout, server=self)
        request = json.dumps({"node": node, "argv": argv, "env": env, "cwd": cwd}).encode()
        _subreaper(self._libc, +1)  # before the server can fork it: it is reparented here
        self._queue.append(pending)
        try:
            socket.send_fds(self.sock, [request], [w] if secrets is None else [w, secrets])
        except OSError as exc:
            self._fail(pending, exc)
        return pending

    def poll(self, pending: PendingSpawn, cancel=None) -> ForkedProcess | None:
        """Never waits: the component's process once the server answered, None while it
        has not. Raises ForkServerError when the server refused, closed its socket, did not
        answer within the request's timeout (it may still be importing: a module that
        hangs as it is imported), or when ``cancel`` (an Event: the launch is stopping) is
        set. The server is then closed (but for a refusal), and the caller starts the
        component with Popen instead."""
        if pending.done:
            raise ForkServerError("the request was given up")
        try:
            self._read_replies()
            if pending.reply is None:
                if self.sock is None:
                    raise OSError("the fork server is closed")
                if cancel is not None and cancel.is_set():
                    raise TimeoutError("plem-launch is stopping")
                if time.monotonic() > pending.deadline:
                    raise TimeoutError(f"no answer in {pending.timeout:g} s (still "
                                       "importing?)")
                return None
        except (OSError, ValueError) as exc:
            self._fail(pending, exc)
        return self._answer(pending)

    def cancel(self, pending: PendingSpawn) -> ForkedProcess | None:
        """Give a request up (the launch is stopping), never waiting on the server: the
        process it started, when the answer is there (the caller stops it), else None. A
        server that has not answered is killed with its process group (a middle process,
        a component not yet let go), so that nothing it was forking is left running."""
        if pending.done:
            return None
        with contextlib.suppress(OSError, ValueError):
            self._read_replies()
        if pending.reply is None and self.proc.poll() is None:
            if self.proc.pid is None:  # a next server not forked yet: its parent hangs
                self.proc.kill()
            else:
                with contextlib.suppress(ProcessLookupError, PermissionError):
                    os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait()
            with contextlib.suppress(OSError, ValueError):
                self._read_replies()  # what it answered before it died
        if pending.reply is None:
            self._finish(pending)
            os.close(pending.r)
            self.close(wait=0)
            return None
        try:
            return self._answer(pending)
        except ForkServerError:
            return None

    def _read_replies(self) -> None:
        """Every answer waiting in the socket, to the oldest requests without one (FIFO; an
        end of file answers each: "closed its socket")."""
        while self.sock is not None and any(p.reply is None for p in self._queue) and \
                select.select([self.sock], [], [], 0)[0]:
            data = self.sock.recv(MAX_MESSAGE)
            next(p for p in self._queue if p.reply is None).reply = json.loads(data or b"{}")

    def _answer(self, pending: PendingSpawn) -> ForkedProcess:
        self._finish(pending)
        reply = pending.reply
        if "pid" not in reply:
            os.close(pending.r)
            raise ForkServerError(reply.get("error", "the fork server closed its socket"))
        self.used = True
        return ForkedProcess(int(reply["pid"]), os.fdopen(pending.r, "rb"),
                             [sys.executable, "-P", "-m", pending.node, *pending.argv])

    def _fail(self, pending: PendingSpawn, exc: Exception):
        """The server is broken: close it, and this request's fds; raises ForkServerError
        (the other requests outstanding fail as they are polled: it is closed)."""
        self._finish(pending)
        os.close(pending.r)
        self.close(wait=0)
        raise ForkServerError(f"the fork server did not answer: {exc}") from None

    def _finish(self, pending: PendingSpawn) -> None:
        """A request answered or given up: the fds it sent are closed, and this process is
        no subreaper once no request is outstanding."""
        if pending.done:
            return
        pending.done = True
        self._queue.remove(pending)
        _subreaper(self._libc, -1)
        os.close(pending.w)
        if pending.secrets is not None:
            os.close(pending.secrets)

    def close(self, wait: float | None = None) -> None:
        """Ask the server to exit (closing the socket); kill it if it has not after
        ``wait`` seconds (default: 0.5 s once it has forked a component, at once before:
        a launch that ends in a usage error must not wait for its imports)."""
        if wait is None:
            wait = 0.5 if self.used else 0.0
        if self.sock is not None:
            self.sock.close()
            self.sock = None
        try:
            self.proc.wait(wait)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        if isinstance(self.proc, ChainedServer):
            self.proc.release()


if __name__ == "__main__":
    sys.exit(main())
