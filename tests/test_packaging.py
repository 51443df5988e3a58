"""`pip install .` (a wheel, not only an editable install) ships the whole source tree under
the names it has in the checkout: every package, the built-in description packages and the
bringups; and nothing else (no tests)."""

import shutil
import subprocess
import sys
import zipfile

from conftest import ROOT

TOPS = ("plem_runtime", "nodes", "configs", "bringup")


def test_the_wheel_holds_the_source_tree_as_it_is(tmp_path):
    # built from a copy: a build/ folder left in the checkout cannot add stale files
    src = tmp_path / "src"
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(
        ".git", ".venv", "build", "*.egg-info", "__pycache__", "artifacts", ".pytest_cache"))
    proc = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps",
                           "-q", "-w", str(tmp_path), str(src)], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr
    wheel = next(tmp_path.glob("plem_runtime-*.whl"))
    names = set(zipfile.ZipFile(wheel).namelist())
    expected = set()
    for top in TOPS:
        for path in (ROOT / top).rglob("*"):
            if path.is_file() and "__pycache__" not in path.parts:
                expected.add(path.relative_to(ROOT).as_posix())
    missing = sorted(expected - names)
    assert not missing, f"not in the wheel: {missing[:10]}"
    shipped_tops = {n.split("/")[0] for n in names if not n.startswith("plem_runtime-")}
    assert shipped_tops == set(TOPS), shipped_tops
