"""`plem create-description` as a real process: the four combinations validate clean, re-runs
never lose a user's edit, writes are atomic, bad input is refused, interactive mode works on
a terminal (pty) and on a pipe, and never hangs."""

import os
import pty
import resource
import select
import signal
import subprocess
import sys
import time

import pytest

from plem_runtime.description.loader import validate
from plem_runtime.launch import Bringup, load_launch_file
from conftest import clean_env, run_plem

EXPECTED = {"package.xml", "CMakeLists.txt", "PLEM_COMPAT_VERSION", "urdf/bot.urdf.xacro",
            "urdf/bot.ros2_control.xacro", "config/joint_limits.yaml"}
MOVEIT = {"srdf/bot.srdf", "config/kinematics.yaml"}
LAUNCH = {"launch/bringup.launch.py"}


def create(tmp_path, *args, **kw):
    return run_plem("create-description", "--output", str(tmp_path), *args, **kw)


def files_of(pkg):
    return {str(p.relative_to(pkg)) for p in pkg.rglob("*") if p.is_file()}


@pytest.mark.parametrize("dof", ["6", "7"])
@pytest.mark.parametrize("moveit", [False, True])
def test_generated_package_validates_with_zero_findings(tmp_path, dof, moveit):
    proc = create(tmp_path, "--name", "bot", "--dof", dof, *(["--with-moveit"] if moveit else []))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    pkg = tmp_path / "bot_description"
    assert files_of(pkg) == EXPECTED | LAUNCH | (MOVEIT if moveit else set())
    report = validate(str(pkg))
    assert report.findings == []
    model = report.description.model
    assert model.dof == int(dof) and model.actuated[0] == "joint1"
    block, = model.ros2_control
    assert block.plugin == "hardware/HardwareInterface"
    assert all(j.command_names() == ["position", "velocity", "acceleration", "effort"]
               and j.state_names() == ["position", "velocity", "effort"] for j in block.joints)
    if moveit:
        srdf = report.description.srdf
        assert srdf.group("arm").chains == (("base_link", "tcp"),)
        assert {s.name for s in srdf.group_states} == {"home", "zero"}
    assert "Validation: bot_description: 0 errors, 0 warnings" in proc.stdout


def test_urdf_follows_the_spec_pattern(tmp_path):
    create(tmp_path, "--name", "bot", "--dof", "6")
    urdf = (tmp_path / "bot_description" / "urdf" / "bot.urdf.xacro").read_text()
    assert '<xacro:arg name="prefix" default=""/>' in urdf
    assert '<xacro:include filename="$(find bot_description)/urdf/bot.ros2_control.xacro"/>' \
        in urdf
    assert '<xacro:bot_ros2_control prefix="$(arg prefix)"/>' in urdf
    assert "<mesh" not in urdf
    rc = (tmp_path / "bot_description" / "urdf" / "bot.ros2_control.xacro").read_text()
    assert '<xacro:macro name="bot_ros2_control" params="prefix:=\'\'">' in rc


def test_every_generated_file_has_a_header_comment(tmp_path):
    create(tmp_path, "--name", "bot", "--dof", "6", "--with-moveit")
    pkg = tmp_path / "bot_description"
    for rel in files_of(pkg) - {"PLEM_COMPAT_VERSION"}:  # one SemVer line, by the spec
        head = (pkg / rel).read_text()[:600]
        assert any(mark in head for mark in ("<!--", "# ", '"""')), rel
        assert "Spec" in head and "edit" in head.lower(), rel


def test_no_launch(tmp_path):
    proc = create(tmp_path, "--name", "bot", "--dof", "6", "--no-launch")
    assert proc.returncode == 0
    pkg = tmp_path / "bot_description"
    assert not (pkg / "launch").exists()
    assert "launch" not in (pkg / "CMakeLists.txt").read_text()


def test_launch_file_builds_the_plan_data(tmp_path):
    create(tmp_path, "--name", "bot", "--dof", "7", "--with-moveit")
    path = tmp_path / "bot_description" / "launch" / "bringup.launch.py"
    bringup = load_launch_file(path)
    assert isinstance(bringup, Bringup)
    assert bringup.arguments_as_given() == {
        "description_package": "bot_description", "rt_driver": "auto",
        "controller_manager": "true", "planner": "auto", "bridge": "true",
        "ai_server": "false"}
    assert bringup.parameters == {"rt_driver": {"rate": 1000}}
    assert callable(bringup.on_ready)
    text = path.read_text()
    assert "robot-specific start-up logic goes here" in text
    assert len(text.splitlines()) < 50


def test_rerun_leaves_identical_files_alone(tmp_path):
    create(tmp_path, "--name", "bot", "--dof", "6")
    pkg = tmp_path / "bot_description"
    mtimes = {rel: (pkg / rel).stat().st_mtime_ns for rel in files_of(pkg)}
    proc = create(tmp_path, "--name", "bot", "--dof", "6")
    assert proc.returncode == 0
    assert "Summary: 0 created, 7 unchanged, 0 skipped, 0 overwritten" in proc.stdout
    assert mtimes == {rel: (pkg / rel).stat().st_mtime_ns for rel in files_of(pkg)}


def test_a_users_edit_survives_a_rerun(tmp_path):
    create(tmp_path, "--name", "bot", "--dof", "6")
    limits = tmp_path / "bot_description" / "config" / "joint_limits.yaml"
    edited = limits.read_text().replace("max_velocity: 2", "max_velocity: 1.5")
    limits.write_text(edited)
    proc = create(tmp_path, "--name", "bot", "--dof", "6")
    assert proc.returncode == 3
    assert "skipped     config/joint_limits.yaml" in proc.stdout
    assert "--diff" in proc.stdout and "--force" in proc.stdout
    assert "1 skipped" in proc.stdout
    assert limits.read_text() == edited
    diff = create(tmp_path, "--name", "bot", "--dof", "6", "--diff")
    assert diff.returncode == 0 and "-    max_velocity: 1.5" in diff.stdout
    assert limits.read_text() == edited


def test_force_overwrites_only_generated_files(tmp_path):
    create(tmp_path, "--name", "bot", "--dof", "6")
    pkg = tmp_path / "bot_description"
    from plem_runtime.description.controllers_config import generate_controllers_yaml
    mine = "# mine\n" + generate_controllers_yaml([f"joint{i}" for i in range(1, 7)])
    user_files = {"meshes/link1.stl": "solid x", "config/controllers.yaml": mine,
                  "launch/other.launch.py": "# mine\n"}
    for rel, text in user_files.items():
        (pkg / rel).parent.mkdir(parents=True, exist_ok=True)
        (pkg / rel).write_text(text)
    (pkg / "urdf" / "bot.urdf.xacro").write_text("<robot name='changed'/>")
    proc = create(tmp_path, "--name", "bot", "--dof", "6", "--force")
    assert proc.returncode == 0
    assert "overwritten urdf/bot.urdf.xacro" in proc.stdout
    assert "1 overwritten" in proc.stdout
    for rel, text in user_files.items():
        assert (pkg / rel).read_text() == text
    assert validate(str(pkg)).ok


def test_adding_moveit_later_creates_only_the_new_files(tmp_path):
    create(tmp_path, "--name", "bot", "--dof", "6")
    proc = create(tmp_path, "--name", "bot", "--dof", "6", "--with-moveit")
    assert proc.returncode == 3  # CMakeLists.txt now installs srdf/: differs, kept
    assert "created     srdf/bot.srdf" in proc.stdout
    assert "skipped     CMakeLists.txt" in proc.stdout


@pytest.mark.parametrize("dof", ["5", "8", "six", "0"])
def test_bad_dof(tmp_path, dof):
    proc = create(tmp_path, "--name", "bot", "--dof", dof)
    assert proc.returncode == 2
    assert "HOW:" in proc.stderr and "custom build" in proc.stderr
    assert not (tmp_path / "bot_description").exists()


@pytest.mark.parametrize("name", ["MyRobot", "1bot", "my-robot", "my__bot", "bot_", "b",
                                  "robot arm"])
def test_bad_names(tmp_path, name):
    proc = create(tmp_path, "--name", name, "--dof", "6")
    assert proc.returncode == 2 and "REP 144" in proc.stderr
    assert list(tmp_path.iterdir()) == []


def test_name_with_description_suffix_is_accepted(tmp_path):
    proc = create(tmp_path, "--name", "bot_description", "--dof", "6")
    assert proc.returncode == 0 and (tmp_path / "bot_description").is_dir()


def test_builtin_collision_needs_force(tmp_path):
    proc = create(tmp_path, "--name", "indy7_v2", "--dof", "6")
    assert proc.returncode == 2 and "built-in" in proc.stderr
    proc = create(tmp_path, "--name", "wim", "--dof", "6")
    assert proc.returncode == 2
    assert create(tmp_path, "--name", "wim", "--dof", "6", "--force").returncode == 0


def test_unwritable_output(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    for out in (blocker, blocker / "sub", "/proc/plem_cannot_write_here"):
        proc = run_plem("create-description", "--name", "bot", "--dof", "6", "--output", str(out))
        assert proc.returncode == 2, proc.stderr
        assert "Cannot write to the output folder" in proc.stderr
        assert "Traceback" not in proc.stderr


def _limit_file_size(limit: int):
    def setup():  # Python ignores SIGXFSZ, so a write past the limit fails with EFBIG
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    return setup


def test_a_full_disk_never_leaves_a_half_written_file(tmp_path):
    create(tmp_path, "--name", "bot", "--dof", "6")
    pkg = tmp_path / "bot_description"
    urdf = pkg / "urdf" / "bot.urdf.xacro"
    urdf.write_text("<robot name='old'/>")
    # writes past 2 kB fail with EFBIG, as on a full disk
    proc = create(tmp_path, "--name", "bot", "--dof", "6", "--force",
                  preexec_fn=_limit_file_size(2048))
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert "Could not write bot_description/urdf/bot.urdf.xacro" in proc.stderr
    assert "Traceback" not in proc.stderr
    assert urdf.read_text() == "<robot name='old'/>"
    assert not [p for p in pkg.rglob(".*plem-tmp*")]


CRASHER = """
import resource, signal, sys
from pathlib import Path
from plem_runtime.atomicio import write_atomic
signal.signal(signal.SIGXFSZ, signal.SIG_DFL)  # Python ignores it by default
resource.setrlimit(resource.RLIMIT_FSIZE, (2048, 2048))
write_atomic(Path(sys.argv[1]), "x" * 100_000)
"""


def test_a_crash_mid_write_leaves_old_or_new_and_the_next_run_cleans_up(tmp_path):
    create(tmp_path, "--name", "bot", "--dof", "6")
    pkg = tmp_path / "bot_description"
    urdf = pkg / "urdf" / "bot.urdf.xacro"
    urdf.write_text("<robot name='old'/>")
    # a process killed in the middle of writing (SIGXFSZ at 2 kB)
    proc = subprocess.run([sys.executable, "-c", CRASHER, str(urdf)], capture_output=True)
    assert proc.returncode == -signal.SIGXFSZ
    assert urdf.read_text() == "<robot name='old'/>"
    assert len(list(pkg.rglob(".*plem-tmp*"))) == 1  # its temporary file, not the target
    proc = create(tmp_path, "--name", "bot", "--dof", "6", "--force")
    assert proc.returncode == 0
    assert not list(pkg.rglob(".*plem-tmp*"))
    assert validate(str(pkg)).ok


# interactive mode --------------------------------------------------------------------------
def test_piped_answers_with_a_bad_one_reasked(tmp_path):
    proc = run_plem("create-description", "--output", str(tmp_path),
                    input="Bad Name\nbot\n9\n7\ny\n")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert proc.stdout.count("Robot name") == 2
    assert proc.stdout.count("Number of joints") == 2
    report = validate(str(tmp_path / "bot_description"))
    assert report.ok and report.description.model.dof == 7
    assert report.description.srdf is not None


def test_partial_flags_ask_only_for_the_rest(tmp_path):
    proc = run_plem("create-description", "--output", str(tmp_path), "--dof", "6",
                    input="bot\n\n")
    assert proc.returncode == 0
    assert "Number of joints" not in proc.stdout
    assert not (tmp_path / "bot_description" / "srdf").exists()


def test_no_stdin_names_the_missing_flags(tmp_path):
    for kw in ({"stdin": subprocess.DEVNULL}, {"preexec_fn": lambda: os.close(0)}):
        proc = subprocess.run([sys.executable, "-m", "plem_runtime", "create-description",
                               "--output", str(tmp_path), "--dof", "6"], capture_output=True,
                              text=True, timeout=30, env=clean_env(), **kw)
        assert proc.returncode == 2
        assert "needs --name" in proc.stderr and "--name <name>" in proc.stderr


def test_a_silent_pipe_does_not_hang(tmp_path):
    proc = subprocess.Popen([sys.executable, "-m", "plem_runtime", "create-description",
                             "--output", str(tmp_path)], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=clean_env(PLEM_PROMPT_TIMEOUT="1"))
    try:
        assert proc.wait(timeout=30) == 2  # stdin stays open and silent
        err = proc.stderr.read()
    finally:
        proc.kill()
        proc.stdin.close()
        proc.stdout.close()
        proc.stderr.close()
    assert "no answer on stdin within 1 s" in err


class Terminal:
    """The master side of a pty: read until a text appears (never past a deadline)."""

    def __init__(self, fd):
        self.fd, self.buf = fd, b""

    def expect(self, text, timeout=20.0):
        deadline = time.monotonic() + timeout
        while text.encode() not in self.buf:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise AssertionError(f"no {text!r} in {self.buf!r}")
            ready, _, _ = select.select([self.fd], [], [], remaining)
            if ready:
                try:
                    chunk = os.read(self.fd, 1024)
                except OSError:
                    break
                if not chunk:
                    break
                self.buf += chunk
        head, _, self.buf = self.buf.partition(text.encode())
        return head.decode(errors="replace")

    def send(self, text):
        os.write(self.fd, text.encode())


def test_interactive_on_a_real_terminal(tmp_path):
    master, slave = pty.openpty()
    proc = subprocess.Popen([sys.executable, "-m", "plem_runtime", "create-description",
                             "--output", str(tmp_path)], stdin=slave, stdout=slave,
                            stderr=slave, env=clean_env(), close_fds=True)
    os.close(slave)
    term = Terminal(master)
    try:
        term.expect("Robot name [my_robot]: ")
        term.send("tty_bot\n")
        term.expect("Number of joints (6 or 7) [6]: ")
        term.send("8\n")
        term.expect("custom build")
        term.expect("Number of joints (6 or 7) [6]: ")
        term.send("\n")
        term.expect("(y/n) [n]: ")
        term.send("yes\n")
        out = term.expect("Next:")
        assert proc.wait(timeout=30) == 0, out
    finally:
        proc.kill()
        os.close(master)
    report = validate(str(tmp_path / "tty_bot_description"))
    assert report.ok and report.description.model.dof == 6 and report.description.srdf
