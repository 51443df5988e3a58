"""The launch folder (plem_runtime.launch.launch_folder) on a machine that is not kind: its
root and its keep count come from the environment, its filesystem may be full or read-only,
and ``--print`` must leave the folders of real launches alone (issue 28, items 11, 12, 17)."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import clean_env, small_tmpfs
from plem_runtime.errors import PlemError
from plem_runtime.launch import launch_folder


def plem_launch(root: Path, *args: str, cwd: Path | None = None, **env: str):
    """plem-launch as a process that must stop before any component starts (bridge and AI
    server off, so that a launch that wrongly goes on binds no fixed port)."""
    return subprocess.run(
        [sys.executable, "-m", "plem_runtime.cli.launch_command", "robot_name:=machine_lf",
         "bridge:=false", "ai_server:=false", "zenoh_listen:=tcp/127.0.0.1:0", *args],
        capture_output=True, text=True, timeout=90, cwd=cwd,
        env=clean_env(PLEM_LAUNCH_ROOT=str(root), **env))


def user_error(proc, *fragments: str) -> None:
    text = proc.stdout + proc.stderr
    assert proc.returncode == 1, text
    assert "Internal error" not in text and "Traceback" not in text, text
    for part in ("WHAT:", "WHY:", "HOW:", *fragments):
        assert part in proc.stderr, text


def left_in(root: Path) -> list[str]:
    """What a failed launch left in the root (folders, temporary files), by name."""
    return sorted(str(p.relative_to(root)) for p in root.rglob("*") if p.name != "filler")


# item 11 --------------------------------------------------------------------------------------
def test_an_empty_launch_root_means_the_default(monkeypatch):
    monkeypatch.setenv("PLEM_LAUNCH_ROOT", "")
    assert launch_folder.root() == Path(launch_folder.DEFAULT_ROOT)


def test_a_relative_launch_root_is_made_absolute_at_launch(tmp_path, monkeypatch):
    """A component works in the launch folder, not in the user's shell's folder: a relative
    root would name another place there."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("PLEM_LAUNCH_ROOT", "rel/launches")
    assert launch_folder.root() == tmp_path / "rel" / "launches"
    assert launch_folder.root().is_absolute()


# item 12 --------------------------------------------------------------------------------------
@pytest.mark.parametrize("value", ["abc", "-1", "0", "1.5", " 3x"])
def test_a_keep_count_that_is_no_count_is_refused_before_anything_is_made(tmp_path, value):
    root = tmp_path / "root"
    root.mkdir(mode=0o700)
    proc = plem_launch(root, PLEM_LAUNCH_KEEP=value)
    user_error(proc, "PLEM_LAUNCH_KEEP")
    assert repr(value) in proc.stderr
    assert left_in(root) == []


def test_an_empty_keep_count_means_the_default(monkeypatch):
    monkeypatch.setenv("PLEM_LAUNCH_KEEP", "")
    assert launch_folder.keep_count() == launch_folder.DEFAULT_KEEP
    monkeypatch.setenv("PLEM_LAUNCH_KEEP", "3")
    assert launch_folder.keep_count() == 3


@pytest.mark.parametrize("free", [0, 8192], ids=["full", "no-room-for-the-urdf"])
def test_a_full_launch_root_is_a_user_error_and_leaves_nothing(tmp_path, free):
    with small_tmpfs(tmp_path / "root", free=free) as root:
        proc = plem_launch(root)
        user_error(proc, "No space left on device", str(root))
        assert left_in(root) == []


def test_a_read_only_launch_root_is_a_user_error_and_leaves_nothing(tmp_path):
    with small_tmpfs(tmp_path / "root", read_only=True) as root:
        proc = plem_launch(root)
        user_error(proc, "Read-only file system", "PLEM_LAUNCH_ROOT")
        assert left_in(root) == []


def test_a_launch_root_below_a_file_is_a_user_error(tmp_path):
    (tmp_path / "passwd").write_text("root:x:0:0::/root:/bin/sh\n")
    proc = plem_launch(tmp_path / "passwd" / "sub")
    user_error(proc, "Not a directory", "PLEM_LAUNCH_ROOT")
    assert (tmp_path / "passwd").read_text().startswith("root:")


def test_a_launch_error_after_the_folder_was_made_leaves_nothing(tmp_path, make_pkg):
    """planner:=true without an SRDF is found once the package is resolved: the folder made
    for the launch does not stay behind, empty."""
    pkg = make_pkg(srdf=False)
    root = tmp_path / "root"
    root.mkdir(mode=0o700)
    proc = plem_launch(root, f"description_package:={pkg}", "planner:=true")
    user_error(proc, "no SRDF")
    assert left_in(root) == []


def test_launch_folder_errors_are_plem_errors_naming_the_cause(tmp_path):
    import errno

    err = launch_folder.folder_error(tmp_path / "wim_launch_x", "write plan.json",
                                     OSError(errno.ENOSPC, os.strerror(errno.ENOSPC)))
    assert isinstance(err, PlemError)
    assert "No space left on device" in err.why and "df " in err.how


# item 17 --------------------------------------------------------------------------------------
def test_prints_never_prune_the_folders_of_real_launches(tmp_path):
    """Ten prints deleted the logs of the last real launch: --print makes no folder, so it
    prunes none either."""
    root = tmp_path / "root"
    root.mkdir(mode=0o700)
    real = []
    for n in range(3):  # the keep count's worth of real launches, the oldest first
        real.append(root / f"wim_launch_20000101_00000{n}")
        (real[-1] / "logs").mkdir(parents=True)
        (real[-1] / "logs" / "rt_driver.log").write_text("what happened\n")
        os.utime(real[-1], (1e9 + n, 1e9 + n))
    for _ in range(4):
        proc = plem_launch(root, "--print", PLEM_LAUNCH_KEEP="3")
        assert proc.returncode == 0, proc.stderr
    assert sorted(root.iterdir()) == real
    assert all((p / "logs" / "rt_driver.log").is_file() for p in real)
