"""The fork server (issue 20): components start as forks of pre-imported processes, and are
still what a fresh ``python -P -m nodes.<name>`` would be to the supervisor, to ``ps`` and to
the kernel: the supervisor's children, each its own process group, with its own command line;
they restart, fall back to fresh processes when a server is gone, and leave nothing behind."""

import os
import signal
import sys
from pathlib import Path

from conftest import (Collector, Launch, component_node, node_pids, robot_name, user_component,
                      wait_for)
from plem_runtime.bus import keys
from plem_runtime.bus import messages as m
from plem_runtime.bus.session import Bus
from plem_runtime.launch.fork_server import starts_components, top_level_imports

COMPONENTS = ("rt_driver", "controller_manager", "planner", "robot_state_publisher",
              "bridge", "ai_server")


def stat(pid: int) -> list[str]:
    """/proc/<pid>/stat's fields after the command name: state, ppid, pgrp, session, ..."""
    return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()


def servers_of(supervisor: int) -> list[int]:
    """The supervisor's fork servers: its child, and the one that child forked."""
    servers = node_pids("plem_runtime.launch.fork_server")
    first = [p for p in servers if stat(p)[1] == str(supervisor)]
    return first + [p for p in servers if stat(p)[1] in {str(f) for f in first}
                    and "nodes." not in Path(f"/proc/{p}/cmdline").read_text()]


def component_pid(launch: Launch, name: str) -> int:
    return next(p for p in node_pids(str(launch.root))
                if f"-m nodes.{name} " in Path(f"/proc/{p}/cmdline").read_bytes()
                .replace(b"\0", b" ").decode(errors="replace"))


def _readable(path: Path) -> bool:
    try:
        path.read_bytes()
        return True
    except OSError:
        return False


def maps(pid: int) -> str:
    return Path(f"/proc/{pid}/maps").read_text()


def test_components_are_forks_that_look_like_fresh_processes(tmp_path):
    with Launch(tmp_path) as launch:
        launch.ready()
        supervisor = launch.proc.pid
        servers = servers_of(supervisor)
        assert len(servers) == 2, launch.text  # the RT loop's own, and the others'
        assert "fork server for rt_driver:" in launch.text
        for name in COMPONENTS:
            pid = component_pid(launch, name)
            _state, ppid, pgrp, session = stat(pid)[:4]
            # the supervisor's child (reparented from the server), its own group and session
            assert int(ppid) == supervisor, name
            assert int(pgrp) == int(session) == pid, name
            cmdline = Path(f"/proc/{pid}/cmdline").read_bytes().decode()
            assert f"-P -m nodes.{name} --plan {launch.launch_dir()}/plan.json" in cmdline
            assert Path(f"/proc/{pid}/comm").read_text().strip() == name[:15]
            assert Path(f"/proc/{pid}/cwd").resolve() == launch.launch_dir().resolve()
            # stdin is /dev/null; stdout and stderr the pipe the supervisor reads
            assert os.readlink(f"/proc/{pid}/fd/0") == "/dev/null"
            assert os.readlink(f"/proc/{pid}/fd/1") == os.readlink(f"/proc/{pid}/fd/2")
            assert os.readlink(f"/proc/{pid}/fd/1").startswith("pipe:")
            # SIGINT was held only until run_node's handlers existed
            blocked = next(line for line in Path(f"/proc/{pid}/status").read_text()
                           .splitlines() if line.startswith("SigBlk:"))
            assert not int(blocked.split()[1], 16) & (1 << (signal.SIGINT - 1)), name
        # the RT driver locks all its memory: it holds none of the others' modules
        assert "numpy" not in maps(component_pid(launch, "rt_driver"))
        assert "numpy" in maps(component_pid(launch, "controller_manager"))
        # the bridge's and the AI server's lazy import, once in their server (each child
        # imported it again: issue 31)
        full = [p for p in servers if "numpy" in maps(p)]
        assert len(full) == 1 and "websockets/speedups" in maps(full[0])
        assert launch.stop(signal.SIGINT) == 0, launch.text
    wait_for(lambda: not servers_of(supervisor) and not node_pids(str(launch.root)),
             timeout=15, what="the components and both fork servers to exit")


def test_fork_server_false_starts_fresh_interpreters(tmp_path):
    with Launch(tmp_path, "fork_server:=false", "planner:=false", "bridge:=false",
                "ai_server:=false") as launch:
        launch.ready()
        assert not servers_of(launch.proc.pid)
        pid = component_pid(launch, "rt_driver")
        argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
        assert argv[1:5] == [b"-P", b"-m", b"nodes.rt_driver", b"--plan"]
        assert "fork server" not in launch.text
        assert launch.stop(signal.SIGINT) == 0, launch.text


def killed_and_started_fresh(launch: Launch, pid: int, times: int) -> int:
    """SIGKILL the controller manager (``pid``) with its server gone: the supervisor says it
    starts fresh, and it runs (the ``times``-th time); its new pid."""
    os.kill(pid, signal.SIGKILL)
    launch.wait_line("controller_manager starts as a fresh process from now on", timeout=30)
    wait_for(lambda: launch.text.count("controller_manager: starting -> running") >= times,
             timeout=30, what=lambda: f"the controller manager back:\n{launch.text}")
    return component_pid(launch, "controller_manager")


def test_a_restart_forks_again_and_without_a_server_starts_fresh(tmp_path):
    with Launch(tmp_path, "planner:=false", "bridge:=false", "ai_server:=false") as launch:
        launch.ready()
        supervisor = launch.proc.pid
        first = component_pid(launch, "controller_manager")
        os.kill(first, signal.SIGKILL)
        launch.wait_line("controller_manager: running -> backoff (killed by SIGKILL")
        wait_for(lambda: launch.text.count("controller_manager: starting -> running") >= 2,
                 timeout=30, what=lambda: f"the controller manager back:\n{launch.text}")
        second = component_pid(launch, "controller_manager")
        assert second != first and int(stat(second)[1]) == supervisor
        assert b"\0" not in Path(f"/proc/{second}/cmdline").read_bytes().rstrip(b"\0")
        # both servers gone: the supervisor starts the next one itself, and says so
        for server in servers_of(supervisor):
            os.kill(server, signal.SIGKILL)
        wait_for(lambda: not servers_of(supervisor), timeout=10, what="the servers gone")
        third = killed_and_started_fresh(launch, second, 3)
        argv = Path(f"/proc/{third}/cmdline").read_bytes().split(b"\0")
        assert argv[1:4] == [b"-P", b"-m", b"nodes.controller_manager"]
        assert launch.stop(signal.SIGINT) == 0, launch.text


def test_the_second_server_ends_with_the_first_and_restarts_start_fresh(tmp_path):
    """Review of the chained servers: the RT driver's server gone (a crash, the OOM
    killer), the second server it forked was init's child and went on forking. Each
    component it forked was then init's too: the supervisor's waitpid said 255 while it
    ran, and its restarts ran out ("giving up"). The second server now ends with the first
    (its parent-death signal), and a restart starts fresh and runs."""
    with Launch(tmp_path, "planner:=false", "bridge:=false", "ai_server:=false") as launch:
        launch.ready()
        supervisor = launch.proc.pid
        lean, full = servers_of(supervisor)
        os.kill(lean, signal.SIGKILL)
        wait_for(lambda: not Path(f"/proc/{full}").exists() or stat(full)[0] == "Z",
                 timeout=10, what="the second server gone with the first")
        # what they had forked runs on: a component's parent is plem-launch, not a server
        first = component_pid(launch, "controller_manager")
        assert stat(first)[0] not in "ZX" and "controller_manager: running ->" not in \
            launch.text, launch.text
        second = killed_and_started_fresh(launch, first, 2)
        assert int(stat(second)[1]) == supervisor
        assert "giving up" not in launch.text and "exit code 255" not in launch.text
        assert launch.stop(signal.SIGINT) == 0, launch.text


#: A component of a user's own whose module cannot import: the server says it could not
#: preload it, and the component fails as a fresh process would, with the traceback.
BROKEN_NODE = "import no_such_module_here\n" + component_node("broken")

BROKEN_LAUNCH = '''
from plem_runtime.launch import Bringup, Component
from plem_runtime.launch.bringups import registry


def generate_bringup():
    broken = Component("broken", node="my_broken", summary="cannot import",
                       restart={"max_restarts": 1, "backoff_initial": 0.1})
    return Bringup(description_package="wim_description", planner=False, bridge=False,
                   ai_server=False, components=(*registry(), broken))
'''


def test_a_component_that_cannot_import_fails_as_a_fresh_process_would(tmp_path):
    launch_file, env = user_component(tmp_path, "my_broken", BROKEN_NODE, BROKEN_LAUNCH)
    with Launch(tmp_path, str(launch_file), env=env) as launch:
        launch.wait_line("fork server: cannot preload no_such_module_here")
        launch.wait_line("broken: starting -> backoff (exited with code 1")
        launch.wait_line("1 restarts within 60 s, giving up", timeout=30)
        assert "ModuleNotFoundError: No module named 'no_such_module_here'" in launch.text
        launch.wait_line("controller_manager: starting -> running")  # the others run on
        launch.stop(signal.SIGINT)


#: A library a user's component imports, which starts a thread as it is imported: the server
#: that preloaded it has two threads, refuses to fork, and its components start fresh.
THREADED_LIB = "import threading, time\nthreading.Thread(target=time.sleep, args=(3600,), " \
               "daemon=True).start()\n"
THREADED_NODE = "import my_threads_lib  # noqa\n" + component_node("threaded")
THREADED_LAUNCH = BROKEN_LAUNCH.replace('"broken"', '"threaded"').replace(
    "my_broken", "my_threaded").replace("cannot import", "starts a thread")


def test_a_server_with_threads_refuses_to_fork(tmp_path):
    launch_file, env = user_component(tmp_path, "my_threaded", THREADED_NODE, THREADED_LAUNCH)
    (tmp_path / "site" / "my_threads_lib.py").write_text(THREADED_LIB)
    with Launch(tmp_path, str(launch_file), env=env) as launch:
        launch.ready(60)
        assert "forking it is unsafe; threaded starts as a fresh process" in launch.text
        argv = next(a for a in (p.read_bytes().split(b"\0") for p in
                                Path("/proc").glob("[0-9]*/cmdline") if _readable(p))
                    if b"my_threaded" in a and str(launch.root).encode() in b" ".join(a))
        assert argv[1:4] == [b"-P", b"-m", b"my_threaded"]  # a fresh interpreter's argv
        assert launch.stop(signal.SIGINT) == 0, launch.text


#: A library that hangs as it is imported (a vendor SDK waiting for its hardware): the
#: server preloading it never answers the spawns behind it.
HANGING_LIB = "import time\ntime.sleep(3600)\n"
HANGING_NODE = "import my_hanging_lib  # noqa\n" + component_node("hanging")
HANGING_LAUNCH = BROKEN_LAUNCH.replace('"broken"', '"hanging"').replace(
    "my_broken", "my_hanging").replace("cannot import", "hangs in its imports")


def test_a_stop_while_a_server_hangs_in_an_import_is_prompt(tmp_path):
    """The supervisor waits for a spawn's answer in slices, watching for the stop: a Ctrl-C
    ends the wait (the reason says so, not the 20 s timeout's "no answer"), the component
    is never started, and nothing is left behind."""
    launch_file, env = user_component(tmp_path, "my_hanging", HANGING_NODE, HANGING_LAUNCH)
    (tmp_path / "site" / "my_hanging_lib.py").write_text(HANGING_LIB)
    launch = Launch(tmp_path, str(launch_file), env=env)
    launch.wait_line("controller_manager: stopped -> starting")  # waiting on the server
    supervisor = launch.proc.pid
    code = launch.stop(signal.SIGINT)
    assert "not started: the fork server did not answer: plem-launch is stopping" in \
        launch.text
    assert "Traceback" not in launch.text
    assert code == 0, launch.text
    wait_for(lambda: not servers_of(supervisor) and not node_pids(str(launch.root)),
             timeout=15, what="the components and both fork servers to exit")


def test_a_hung_spawn_delays_neither_the_status_nor_another_components_restart(
        tmp_path, request):
    """The supervision loop never waits on a fork server: while the server of every
    component but the RT driver hangs in an import (its spawns unanswered), the status keeps
    arriving, and the RT driver, SIGKILLed, is restarted; the launch then stops at once,
    leaving nothing behind."""
    robot = robot_name(request)
    launch_file, env = user_component(tmp_path, "my_hanging", HANGING_NODE, HANGING_LAUNCH)
    (tmp_path / "site" / "my_hanging_lib.py").write_text(HANGING_LIB)
    fallback = "starts as a fresh process"
    launch = Launch(tmp_path, str(launch_file), f"robot_name:={robot}", env=env)
    supervisor = launch.proc.pid
    try:
        launch.wait_line("controller_manager: stopped -> starting")  # waiting on the server
        key = keys.key(keys.SUPERVISOR_STATUS, robot)
        with Bus.open(robot, connect=[launch.endpoint]) as bus:
            col = Collector(bus.session, key)

            def stamps() -> list[float]:
                return [m.decode(b, m.SupervisorStatus).stamp for _, _, b in col.of(key)]

            wait_for(lambda: len(stamps()) >= 3 or fallback in launch.text, timeout=60,
                     what=lambda: f"supervisor status:\n{launch.text}")
            assert fallback not in launch.text, "no status while the spawn hung"
            assert stamps() == sorted(stamps()) and stamps()[0] < stamps()[-1]
            launch.wait_line("rt_driver: starting -> running")
            os.kill(component_pid(launch, "rt_driver"), signal.SIGKILL)
            wait_for(lambda: launch.text.count("rt_driver: starting -> running") >= 2
                     or fallback in launch.text, timeout=60,
                     what=lambda: f"the RT driver back:\n{launch.text}")
            assert fallback not in launch.text, "the restart waited for the hung spawn"
            assert "rt_driver: running -> backoff (killed by SIGKILL" in launch.text
            before = len(stamps())
            wait_for(lambda: len(stamps()) >= before + 2, timeout=60,
                     what="the status after the restart")
            assert fallback not in launch.text
            col.close()
        assert launch.stop(signal.SIGINT) == 0, launch.text
        assert "not started: the fork server did not answer: plem-launch is stopping" in \
            launch.text
        assert "Traceback" not in launch.text
    finally:
        launch.stop()
    wait_for(lambda: not servers_of(supervisor) and not node_pids(str(launch.root)),
             timeout=15, what="the components and both fork servers to exit")


def test_top_level_imports_reads_the_source_and_leaves_nodes_out(tmp_path, monkeypatch):
    (tmp_path / "my_probe.py").write_text(
        "from __future__ import annotations\nimport json, os.path\n"
        "from plem_runtime.bus import keys\nfrom . import sibling\nimport nodes.bridge\n"
        "def f():\n    import numpy\n"
        "STARTUP_IMPORTS = ('email.message', 'nodes.planner')\n")
    (tmp_path / "my_probe2.py").write_text("STARTUP_IMPORTS: str = 'email.message'\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    # (with what it imports inside functions at every start, as it says)
    assert top_level_imports("my_probe") == ["json", "os.path", "plem_runtime.bus",
                                             "email.message"]
    assert "my_probe" not in sys.modules  # read, never imported
    assert top_level_imports("my_probe2") == ["email.message"]  # (annotated, one name)
    assert top_level_imports("no_such_module_at_all") == []


def test_the_server_is_wanted_only_when_plem_launch_starts_several_components():
    assert starts_components([]) and starts_components(["robot_type:=indyrp2", "start:=ordered"])
    for flag in ("--print", "--help", "--version", "--only=rt_driver", "--only=router"):
        assert not starts_components([flag, "robot_type:=indyrp2"]), flag


def test_no_fork_server_to_be_had_is_no_traceback(monkeypatch, capsys):
    """When the servers cannot start (no process or socket to spare), plem-launch goes on
    without them; here it reaches the usage error, WHAT/WHY/HOW and exit 2."""
    import plem_runtime.launch.fork_server as fork_server
    from plem_runtime.cli import launch_command

    def refuse():
        raise OSError(24, "Too many open files")

    monkeypatch.setattr(fork_server, "ForkServers", refuse)
    assert launch_command.main(["no_such_argument:=1"]) == 2
    err = capsys.readouterr().err
    assert "no_such_argument" in err and "Traceback" not in err


def test_outstanding_requests_are_answered_in_order_and_leave_nothing_open(tmp_path):
    """ForkServer.request never waits; several requests on one server are matched to their
    answers in order, poll never waits either, and once none is outstanding every fd a
    request held is closed and this process is no subreaper any more."""
    import ctypes
    import select

    from plem_runtime.launch.fork_server import BASE, ForkServer, ForkServerError

    libc = ctypes.CDLL(None, use_errno=True)

    def subreaper() -> int:
        flag = ctypes.c_int(-1)
        libc.prctl(37, ctypes.byref(flag), 0, 0, 0)  # PR_GET_CHILD_SUBREAPER
        return flag.value

    fds = len(os.listdir("/proc/self/fd"))
    server = ForkServer(BASE)
    try:
        env = {"PATH": os.environ.get("PATH", "")}
        first = server.request("this", [], env, str(tmp_path), timeout=60)
        second = server.request("this", ["x"], env, str(tmp_path), timeout=60)
        assert subreaper() == 1
        got = {}
        while len(got) < 2:
            for pending in (first, second):
                if pending not in got:
                    proc = server.poll(pending)
                    if proc is not None:
                        got[pending] = proc
            select.select([server.sock], [], [], 0.1)
        assert subreaper() == 0
        procs = [got[first], got[second]]
        assert procs[0].pid != procs[1].pid
        assert procs[0].args[-1] == "this" and procs[1].args[-1] == "x"
        for proc in procs:
            assert proc.wait(30) == 0
            assert b"Beautiful is better than ugly" in proc.stdout.read()
            proc.stdout.close()
        try:
            server.poll(first)  # answered already
        except ForkServerError:
            pass
        else:
            raise AssertionError("a request answered twice")
    finally:
        server.close()
        server.stdout.close()  # (plem-launch's LogPump reads it)
    assert server.proc.poll() is not None
    assert len(os.listdir("/proc/self/fd")) == fds


def test_a_cancelled_request_to_a_hung_server_leaves_nothing(tmp_path, monkeypatch):
    """cancel never waits on a server hung in an import: the server is killed, nothing was
    started, the request's fds are closed and this process is no subreaper any more."""
    import ctypes

    from plem_runtime.launch.fork_server import ForkServer

    (tmp_path / "my_hanging_lib.py").write_text(HANGING_LIB)
    monkeypatch.setenv("PYTHONPATH", str(tmp_path))
    libc = ctypes.CDLL(None, use_errno=True)
    flag = ctypes.c_int(-1)
    fds = len(os.listdir("/proc/self/fd"))
    server = ForkServer(("my_hanging_lib",))
    try:
        pending = server.request("this", [], {}, str(tmp_path), timeout=60,
                                 secret_env={"MY_TOKEN": "s3cret"})
        assert server.poll(pending) is None  # hung: no answer, and no wait
        assert server.cancel(pending) is None
        libc.prctl(37, ctypes.byref(flag), 0, 0, 0)  # PR_GET_CHILD_SUBREAPER
        assert flag.value == 0
        assert server.proc.poll() is not None and not server.alive
    finally:
        server.close()
        server.stdout.close()
    assert len(os.listdir("/proc/self/fd")) == fds


def test_the_second_server_is_forked_from_the_first_and_stands_alone(tmp_path,
                                                                    monkeypatch):
    """Issue 31: the components' server is forked from the RT loop's once BASE is imported
    (they shared 30 ms of interpreter start and 90 ms of imports, each on its own). It is
    a server of its own: its own group, socket and output, numpy for itself only; and a
    first server that hangs before it could fork it is killed by a cancel on the second,
    which never comes, and nothing is left open or running."""
    import ctypes
    import select

    from plem_runtime.launch.fork_server import BASE, ForkServer

    fds = len(os.listdir("/proc/self/fd"))
    first = ForkServer(BASE, then=("numpy",))
    second = first.next
    try:
        pending = second.request("this", [], {}, str(tmp_path), timeout=60)
        assert select.select([second.sock], [], [], 60)[0], "no answer"
        proc = second.poll(pending)
        assert proc.wait(30) == 0  # (the module "this" prints the Zen of Python and ends)
        proc.stdout.close()
        pid = second.proc.pid
        assert stat(pid)[1] == str(first.proc.pid)  # forked by the first
        assert int(stat(pid)[2]) == pid != first.proc.pid  # its own process group
        assert "numpy" in maps(pid) and "numpy" not in maps(first.proc.pid)
        assert second.alive and first.alive
    finally:
        second.close()
        first.close()
        for server in (first, second):
            server.stdout.close()
    wait_for(lambda: not Path(f"/proc/{pid}").exists() or stat(pid)[0] == "Z",
             timeout=15, what="the second server to exit")
    assert len(os.listdir("/proc/self/fd")) == fds

    (tmp_path / "my_hanging_lib.py").write_text(HANGING_LIB)
    monkeypatch.setenv("PYTHONPATH", str(tmp_path))
    first = ForkServer(("my_hanging_lib",), then=("json",))
    second = first.next
    try:
        pending = second.request("this", [], {}, str(tmp_path), timeout=60)
        assert second.poll(pending) is None and second.proc.pid is None  # not forked yet
        assert second.cancel(pending) is None
        assert first.proc.poll() is not None and not second.alive  # the first was killed
        flag = ctypes.c_int(-1)
        ctypes.CDLL(None).prctl(37, ctypes.byref(flag), 0, 0, 0)  # PR_GET_CHILD_SUBREAPER
        assert flag.value == 0
    finally:
        second.close()
        first.close()
        for server in (first, second):
            server.stdout.close()
    assert len(os.listdir("/proc/self/fd")) == fds


def test_a_request_cancelled_after_its_answer_gives_the_process_to_stop(tmp_path):
    """The answer came before the cancel: cancel returns the process (the supervisor stops
    it), so no component is left running unknown."""
    import select

    from plem_runtime.launch.fork_server import BASE, ForkServer

    server = ForkServer(BASE)
    try:
        pending = server.request("this", [], {}, str(tmp_path), timeout=60)
        assert select.select([server.sock], [], [], 60)[0], "no answer"
        proc = server.cancel(pending)
        assert proc is not None and proc.wait(30) == 0
        proc.stdout.close()
    finally:
        server.close()
        server.stdout.close()


def test_a_scan_of_the_plugins_is_read_by_every_later_lookup(monkeypatch, tmp_path):
    """Issue 31: each component read every installed package's entry points at its start
    (10-20 ms each, after importlib.metadata's own 15-30 ms). A fork server scans once,
    before it forks, and its children look plugins up in that scan."""
    import importlib.metadata

    from plem_runtime import plugins

    monkeypatch.setattr(plugins, "_SCANNED", None)
    before = plugins.installed(plugins.BACKENDS_GROUP)
    assert "sim" in before, before  # (the runtime's own are registered too)
    plugins.scan()

    def no_more_reads(**kwargs):
        raise AssertionError("read the installed packages again")
    monkeypatch.setattr(importlib.metadata, "entry_points", no_more_reads)
    assert plugins.installed(plugins.BACKENDS_GROUP).keys() == before.keys()
    assert plugins.load(plugins.BACKENDS_GROUP, "sim", "backend").__name__ == "SimulatedArm"
    # a package installed since (a folder of the import path changed): read again
    monkeypatch.undo()
    monkeypatch.setattr(plugins, "_SCANNED", None)
    site = tmp_path / "site"
    site.mkdir()
    monkeypatch.syspath_prepend(str(site))
    plugins.scan()
    dist = site / "late_plugin-1.0.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: late-plugin\nVersion: 1.0\n")
    (dist / "entry_points.txt").write_text("[plem.backends]\nlate = late_plugin:Arm\n")
    os.utime(site, ns=(0, 1))  # (a modification time of its own, however coarse the clock)
    assert "late" in plugins.installed(plugins.BACKENDS_GROUP)



def test_the_fork_server_starts_without_the_launch_files_names():
    """Issue 31: importing plem_runtime.launch.fork_server ran the part's __init__, which
    imported the launch-file names (launch_file, bringups, arguments: 30 ms), before
    plem-launch could start the servers, and in each server. They are imported at their
    first use now; a launch file's ``from plem_runtime.launch import Bringup`` still works."""
    import subprocess

    probe = ("import sys, plem_runtime.launch.fork_server as fs\n"
             "for m in fs.BASE: __import__(m)\n"
             "print(sorted(m for m in sys.modules if m in ('plem_runtime.launch.launch_file',"
             " 'plem_runtime.launch.bringups', 'plem_runtime.launch.arguments')))\n"
             "from plem_runtime.launch import Bringup, Component, profile, load_launch_file\n"
             "print(Bringup.__name__, Component.__name__, callable(profile))\n")
    out = subprocess.run([sys.executable, "-P", "-c", probe], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split("\n")[:2] == ["[]", "Bringup Component True"], out.stdout
    # and a module of the part is an attribute of it, as when __init__ imported them all
    probe = ("import plem_runtime.launch as part\n"
             "print(part.launch_file.__name__, part.arguments.__name__, part.rosargs.__name__)")
    out = subprocess.run([sys.executable, "-P", "-c", probe], capture_output=True, text=True,
                         timeout=60)
    assert out.stdout.split() == ["plem_runtime.launch.launch_file",
                                  "plem_runtime.launch.arguments",
                                  "plem_runtime.launch.rosargs"], out.stderr
