"""Shared fixtures: packages rendered into tmp folders, and the `plem` command as a process."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from plem_runtime.builtin_robots import arm_spec
from plem_runtime.scaffold import render

ROOT = Path(__file__).resolve().parent.parent
CORPUS = ROOT.parent / "shared" / "corpus"
sys.path.insert(0, str(Path(__file__).parent))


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
