"""Shared fixtures: packages rendered into tmp folders, and the `plem` command as a process."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from plem_runtime.description.builtin_robots import arm_spec
from plem_runtime.description.scaffold import render

ROOT = Path(__file__).resolve().parent.parent
CORPUS = ROOT.parent / "shared" / "corpus"
sys.path.insert(0, str(Path(__file__).parent))


#: The start of a roslibpy script run as its own process (roslibpy's twisted reactor runs
#: once per process): imports and a wait_for of its own.
ROSLIBPY_PRELUDE = textwrap.dedent("""
    import json, sys, time
    import roslibpy

    def wait_for(cond, timeout=20):
        end = time.monotonic() + timeout
        while not cond():
            if time.monotonic() > end:
                raise SystemExit("timed out")
            time.sleep(0.02)
""")


def write_package(root: Path, files: dict[str, str]) -> None:
    for rel, text in files.items():
        path = root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)


@pytest.fixture
def make_pkg(tmp_path):
    """make_pkg(name="testbot", robot_type="indy7_v2", srdf=True, drop=(), files={}) -> path.

    Renders a valid package (the scaffold's output), then removes ``drop`` files and
    writes ``files`` over it, so each test states only what it breaks."""
    def make(name: str = "testbot", robot_type: str = "indy7_v2", srdf: bool = True,
             drop: tuple[str, ...] = (), files: dict[str, str] | None = None) -> Path:
        spec = arm_spec(robot_type, robot=name, package=f"{name}_description")
        rendered = render(spec)
        if not srdf:
            rendered = {k: v for k, v in rendered.items()
                        if not k.startswith("srdf/") and k != "config/kinematics.yaml"}
        pkg = tmp_path / f"{name}_description"
        write_package(pkg, rendered)
        for rel in drop:
            (pkg / rel).unlink()
        write_package(pkg, files or {})
        return pkg
    return make


def with_plugin(pkg: Path, plugin: str = "mock_components/GenericSystem") -> Path:
    """A rendered package whose ros2_control block names ``plugin`` instead of the RT
    driver's."""
    rc = next((pkg / "urdf").glob("*.ros2_control.xacro"))
    text = rc.read_text()
    assert "<plugin>hardware/HardwareInterface" in text
    rc.write_text(text.replace("<plugin>hardware/HardwareInterface", f"<plugin>{plugin}"))
    return pkg


def make_continuous(pkg: Path, joint: str = "joint5") -> Path:
    """Turn a rendered package's ``joint`` into a continuous joint (URDF type, and no
    position range in joint_limits.yaml)."""
    import re

    urdf = next((pkg / "urdf").glob("*.urdf.xacro"))
    text = urdf.read_text()
    old = f'<joint name="${{prefix}}{joint}" type="revolute">'
    assert old in text
    urdf.write_text(text.replace(old, f'<joint name="${{prefix}}{joint}" type="continuous">'))
    limits = pkg / "config" / "joint_limits.yaml"
    head, _, rest = limits.read_text().partition(f"  {joint}:\n")
    entry, nl, tail = rest.partition("\n  joint")
    entry = re.sub(r"    (min|max)_position:.*\n", "", entry + "\n")
    entry = entry.replace("has_position_limits: true", "has_position_limits: false")
    limits.write_text(head + f"  {joint}:\n" + entry.rstrip("\n") + nl + tail)
    return pkg


def component_node(name: str, *, before: str = "", ready: str = "") -> str:
    """The source of a component type of a user's own: it runs ``before``, opens its bus,
    declares its liveliness token, runs ``ready`` and waits to be stopped. ``before`` and
    ``ready`` are statements, written at the left margin; ``ctx`` is in scope."""
    def indent(code: str, n: int) -> str:
        return textwrap.indent(textwrap.dedent(code).strip("\n"), " " * n) + "\n" if code else ""
    return ("import os\nimport signal\nimport sys\n\n"
            "from plem_runtime.bus import keys\n"
            "from plem_runtime.bus.session import Bus\n"
            "from plem_runtime.launch.node_runtime import run_node\n\n\n"
            "def work(ctx):\n" + indent(before, 4)
            + f"    with Bus.for_plan(ctx.plan, {name!r}) as bus:\n"
            f"        token = bus.token(keys.ALIVE, component={name!r})\n"
            + indent(ready, 8)
            + "        ctx.stop.wait()\n        token.undeclare()\n    return 0\n\n\n"
            f"sys.exit(run_node({name!r}, None, work))\n")


def user_component(tmp_path: Path, module: str, source: str, launch_source: str,
                   launch_name: str = "user.launch.py") -> tuple[Path, dict[str, str]]:
    """A component module on its own PYTHONPATH and the launch file that uses it: (launch
    file, the environment plem-launch needs)."""
    site = tmp_path / "site"
    site.mkdir(exist_ok=True)
    (site / f"{module}.py").write_text(source)
    launch_file = tmp_path / launch_name
    launch_file.write_text(launch_source)
    return launch_file, {"PYTHONPATH": str(site)}


def clean_env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items()
           if k not in ("PLEM_PACKAGE_PATH", "AMENT_PREFIX_PATH", "ROS_PACKAGE_PATH")}
    env.update(extra)
    return env


def run_plem(*args: str, env: dict[str, str] | None = None, timeout: float = 60,
             input: str | None = None, cwd: Path | None = None, **kw):
    """Run `plem ARGS` as a real process (python -m plem_runtime)."""
    return subprocess.run([sys.executable, "-m", "plem_runtime", *args], capture_output=True,
                          text=True, timeout=timeout, env=env or clean_env(), input=input,
                          cwd=cwd, **kw)


@pytest.fixture
def corpus() -> Path:
    if not CORPUS.is_dir():
        pytest.skip("the vendor corpus (../shared/corpus) is not on this machine")
    return CORPUS


# --- Zenoh and processes ---------------------------------------------------------------------
import socket
import threading
import time as _time


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def router():
    """A Zenoh router in the test process on an ephemeral loopback port; yields its endpoint."""
    from plem_runtime.bus.session import open_session

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    session = open_session("router", listen=[endpoint])
    try:
        yield endpoint
    finally:
        session.close()


def wait_for(condition, timeout: float = 15.0, interval: float = 0.02, what: str = "condition"):
    """Poll ``condition()`` until it returns a truthy value; fail after ``timeout``."""
    deadline = _time.monotonic() + timeout
    while True:
        value = condition()
        if value:
            return value
        if _time.monotonic() > deadline:
            if callable(what):  # a description made when it fails (the state it found)
                what = what()
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        _time.sleep(interval)


def trajectory_mode(client):
    """Request TRAJECTORY and wait until the driver accepts commands."""
    import time

    asked = time.time()
    assert client.set_mode("TRAJECTORY").accepted
    wait_for(lambda: client.robot_state(newer_than=asked).accepting_commands,
             what="accepting commands")


def brake(client, what: str, timeout: float = 10.0):
    """Request BRAKED until the driver grants it (once the arm is stopped); on a timeout the
    failure shows the last refusal and the robot state."""
    replies = []
    wait_for(lambda: replies.append(client.set_mode("BRAKED")) or replies[-1].accepted,
             timeout=timeout, interval=0.2,
             what=lambda: f"{what}: {replies[-1]} {client.robot_state()}")


class Collector:
    """Subscribes to a key expression and keeps every sample (key, encoding, bytes)."""

    def __init__(self, session, key_expr: str) -> None:
        self.samples: list[tuple[str, str, bytes]] = []
        self._lock = threading.Lock()
        self._sub = session.declare_subscriber(key_expr, self._on)

    def _on(self, sample) -> None:
        with self._lock:
            self.samples.append((str(sample.key_expr), str(sample.encoding),
                                 sample.payload.to_bytes()))

    def of(self, key: str) -> list[tuple[str, str, bytes]]:
        with self._lock:
            return [s for s in self.samples if s[0] == key]

    def latest(self, key: str, type_):
        from plem_runtime.bus import messages as m

        items = self.of(key)
        return m.decode(items[-1][2], type_) if items else None

    def close(self) -> None:
        self._sub.undeclare()


class Node:
    """A component started as a real process (python -m nodes.<name>)."""

    def __init__(self, name: str, *args: str, env: dict | None = None) -> None:
        import subprocess as sp

        self.name = name
        self.proc = sp.Popen([sys.executable, "-m", f"nodes.{name}", *args],
                             stdout=sp.PIPE, stderr=sp.STDOUT, text=True,
                             env=env or clean_env())
        self.output: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.output.append(line.rstrip("\n"))

    @property
    def text(self) -> str:
        return "\n".join(self.output)

    def wait_line(self, fragment: str, timeout: float = 20.0) -> str:
        return wait_for(lambda: next((ln for ln in self.output if fragment in ln), None),
                        timeout,
                        what=lambda: f"{fragment!r} in the output of {self.name}:\n{self.text}")

    def stop(self, sig=None, timeout: float = 15.0) -> int:
        import signal as _signal

        if self.proc.poll() is None:
            self.proc.send_signal(sig or _signal.SIGTERM)
        try:
            code = self.proc.wait(timeout)
        except Exception:
            self.proc.kill()
            code = self.proc.wait(5)
        self._reader.join(5)
        return code

    def __enter__(self) -> "Node":
        return self

    def __exit__(self, *exc) -> None:
        self.stop()
        if self.proc.poll() is None:
            self.proc.kill()


def robot_name(request) -> str:
    """A robot name unique to the test (segments and keys never collide between tests).
    PLEM_TEST_SALT gives two checkouts that run the suite at once their own names."""
    import hashlib

    salt = os.environ.get("PLEM_TEST_SALT", "")
    return "t" + hashlib.sha1((salt + request.node.nodeid).encode()).hexdigest()[:10]


class Launch:
    """``plem-launch`` as a real process, on its own loopback port and launch root."""

    def __init__(self, tmp_path: Path, *args: str, env: dict | None = None,
                 port: int | None = None, listen: bool = True,
                 command: list[str] | None = None, cwd: Path | None = None,
                 root: Path | None = None) -> None:
        import subprocess as sp

        self.port = port or free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.root = root or tmp_path / f"launch-{self.port}"
        extra = [f"zenoh_listen:={self.endpoint}"] if listen else []
        if not any(a.startswith("ai_port:=") for a in args):
            self.ai_port = free_port()  # not openpi's 8000: tests never clash with a server
            extra.append(f"ai_port:={self.ai_port}")
        else:
            self.ai_port = int(next(a for a in args if a.startswith("ai_port:="))[9:])
        self.env = clean_env(PLEM_LAUNCH_ROOT=str(self.root), **(env or {}))
        command = command or [sys.executable, "-m", "plem_runtime.cli.launch_command"]
        self.proc = sp.Popen([*command, *args, *extra], stdout=sp.PIPE, stderr=sp.STDOUT,
                             text=True, env=self.env, cwd=cwd)
        self.output: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.output.append(line.rstrip("\n"))

    @property
    def text(self) -> str:
        return "\n".join(self.output)

    def wait_line(self, fragment: str, timeout: float = 30.0) -> str:
        return wait_for(lambda: next((ln for ln in self.output if fragment in ln), None)
                        or (self.proc.poll() is not None and fragment in self.text and
                            fragment), timeout,
                        what=lambda: f"{fragment!r} in plem-launch's output:\n{self.text}")

    def ready(self, timeout: float = 30.0) -> None:
        self.wait_line("all components running", timeout)

    def launch_dir(self) -> Path:
        dirs = sorted(self.root.glob("wim_launch_*"))
        assert dirs, f"no launch folder under {self.root}"
        return dirs[-1]

    def stop(self, sig=None, timeout: float = 30.0) -> int:
        import signal as _signal

        if self.proc.poll() is None:
            self.proc.send_signal(sig or _signal.SIGTERM)
        try:
            code = self.proc.wait(timeout)
        except Exception:
            self.proc.kill()
            code = self.proc.wait(5)
        self._reader.join(5)
        return code

    def __enter__(self) -> "Launch":
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def node_pids(fragment: str) -> list[int]:
    """Pids of running processes whose command line contains ``fragment``; and the fork
    servers whose environment does (a launch's PLEM_LAUNCH_ROOT: their command line names
    no launch)."""
    out = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            cmd = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode()
            if "plem_runtime.launch.fork_server" in cmd and fragment not in cmd:
                cmd += (entry / "environ").read_bytes().replace(b"\0", b" ").decode(
                    errors="replace")
        except OSError:
            continue
        if fragment in cmd and ("plem_runtime" in cmd or " nodes." in cmd):
            out.append(int(entry.name))
    return out


def _anothers(path: Path) -> bool:
    """Whether a segment in /dev/shm belongs to a process outside this session's tree: one
    that still maps it, or whose owner's pid (zenoh names its files with it) is not ours."""
    me = os.getpid()
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit() or int(proc.name) == me:
            continue
        try:
            if str(path) in (proc / "maps").read_text() and not _descends(int(proc.name), me):
                return True
        except OSError:
            continue
    return False


def _descends(pid: int, ancestor: int) -> bool:
    while pid > 1:
        if pid == ancestor:
            return True
        try:
            stat = Path(f"/proc/{pid}/stat").read_text()
        except OSError:
            return False
        pid = int(stat.rsplit(")", 1)[1].split()[1])
    return False


@pytest.fixture(scope="session", autouse=True)
def nothing_left_in_dev_shm():
    """No test may leave a shared-memory segment behind (ours or zenoh's). With
    PLEM_TEST_SALT set, another checkout's suite may be running beside this one (its
    segments come and go meanwhile): then only our own segments count, those of the
    processes this session started (a segment names no test, a process tree does)."""
    shm = Path("/dev/shm")
    before = set(shm.iterdir()) if shm.is_dir() else set()
    yield
    after = set(shm.iterdir()) if shm.is_dir() else set()
    leaked = sorted(str(p) for p in after - before)
    if os.environ.get("PLEM_TEST_SALT"):
        leaked = [p for p in leaked if not _anothers(Path(p))]
    assert not leaked, f"left in /dev/shm: {leaked}"


#: What a run may add to the checkout: pytest's and hypothesis' caches, the saved screenshots
RUN_FILES = {".pytest_cache", ".hypothesis", "__pycache__", "artifacts"}


@pytest.fixture(scope="session", autouse=True)
def nothing_left_in_the_checkout():
    """No test may leave a file in the checkout root or tests/ (a bag folder `plem record`
    made in the working directory was once committed)."""
    folders = (ROOT, ROOT / "tests")
    before = {f: set(os.listdir(f)) for f in folders}
    yield
    left = sorted(str((f / name).relative_to(ROOT)) for f in folders
                  for name in set(os.listdir(f)) - before[f] if name not in RUN_FILES)
    assert not left, f"left in the checkout: {left}"


# --- a filesystem of a chosen size (issue 28, items 10 and 12) --------------------------------
import contextlib as _contextlib


@_contextlib.contextmanager
def small_tmpfs(folder: Path, size: str = "64k", *, free: int = 0, read_only: bool = False):
    """A tmpfs of ``size`` mounted on ``folder`` (root only: skips the test otherwise),
    filled until ``free`` bytes are left, remounted read-only with ``read_only``; unmounted
    when the block ends."""
    folder.mkdir(parents=True, exist_ok=True)
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size},mode=700", "tmpfs",
                              str(folder)], capture_output=True, text=True)
    if mounted.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {mounted.stderr.strip()}")
    try:
        fill(folder, free)
        if read_only:
            subprocess.run(["mount", "-o", "remount,ro", str(folder)], check=True)
        yield folder
    finally:
        subprocess.run(["umount", str(folder)], check=True)


def fill(folder: Path, free: int = 0) -> None:
    """Write a file into ``folder`` until its filesystem has at most ``free`` bytes left."""
    st = os.statvfs(folder)
    room = st.f_bavail * st.f_frsize - free
    with open(folder / "filler", "wb") as f:
        try:
            f.write(b"\0" * max(0, room))
            f.flush()
        except OSError:  # full: what was asked for
            pass


def latest_status(robot: str, endpoint: str) -> m.SupervisorStatus:
    """The robot's supervisor status, as one sent after this call."""
    import time

    asked = time.time()
    from plem_runtime.bus import keys
    from plem_runtime.bus import messages as m
    from plem_runtime.bus.session import Bus

    with Bus.open(robot, connect=[endpoint]) as bus:
        key = keys.key(keys.SUPERVISOR_STATUS, robot)
        col = Collector(bus.session, key)
        try:
            return wait_for(lambda: (s := col.latest(key, m.SupervisorStatus)) is not None
                            and s.stamp > asked and s, timeout=10,
                            what=f"a status of {robot}'s supervisor")
        finally:
            col.close()
