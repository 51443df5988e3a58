"""The installed runtime, as a user runs it: a plain (non-editable) `pip install .`, started
from the root of a checkout and from an unrelated folder. Every component comes up, each in
the launch folder as its working directory, running the installed code (never the checkout's,
which the working directory would otherwise put first on sys.path)."""

import signal
import subprocess
import sys
import sysconfig
import urllib.request
from pathlib import Path

import pytest

from conftest import ROOT, Launch, clean_env, free_port, node_pids

COMPONENTS = ("rt_driver", "controller_manager", "planner", "robot_state_publisher", "bridge",
              "ai_server")


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """A venv with plem-runtime installed from a wheel; its dependencies come from this
    test environment through PYTHONPATH (not a site folder: its editable finder stays off)."""
    venv = tmp_path_factory.mktemp("installed") / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True,
                   timeout=120)
    proc = subprocess.run([sys.executable, "-m", "pip", "--python", str(venv / "bin/python"),
                           "install", "-q", "--no-deps", str(ROOT)], capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    return venv, {"PYTHONPATH": sysconfig.get_paths()["purelib"]}


def test_the_installed_code_is_what_the_checkout_root_imports(installed):
    venv, env = installed
    proc = subprocess.run([str(venv / "bin/python"), "-P", "-c",
                           "import plem_runtime, nodes, configs, bringup; "
                           "print(*(m.__file__ for m in (plem_runtime, nodes, configs, bringup)))"],
                          cwd=ROOT, env=clean_env(**env), capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 0, proc.stderr
    for path in proc.stdout.split():
        assert Path(path).is_relative_to(venv), path


@pytest.mark.parametrize("where", ["checkout root", "unrelated folder"])
def test_the_installed_runtime_brings_the_robot_up_from_anywhere(installed, where, tmp_path):
    venv, env = installed
    cwd = ROOT if where == "checkout root" else tmp_path / "somewhere"
    cwd.mkdir(exist_ok=True)
    port = free_port()
    with Launch(tmp_path, f"bridge_port:={port}", command=[str(venv / "bin/plem-launch")],
                cwd=cwd, env=env) as launch:
        launch.ready(90)
        for name in COMPONENTS:
            assert f"{name}: starting -> running" in launch.text, name
        # the dashboard's 3D view is package data: served from the installed copy
        for path in ("/web/view.js", "/web/vendor/three/three.module.min.js",
                     "/web/vendor/urdf-loader/URDFLoader.js"):
            with urllib.request.urlopen(f"http://127.0.0.1:{port}{path}", timeout=10) as r:
                assert r.status == 200 and len(r.read()) > 1000, path
        folder = launch.launch_dir().resolve()
        pids = node_pids(str(launch.root))
        children = [p for p in pids if " nodes." in Path(f"/proc/{p}/cmdline").read_bytes()
                    .replace(b"\0", b" ").decode()]
        assert len(children) == len(COMPONENTS)
        for pid in children:
            assert Path(f"/proc/{pid}/cwd").resolve() == folder
        code = launch.stop(signal.SIGINT)
    assert code == 0, launch.text
    assert not node_pids(str(launch.root))
