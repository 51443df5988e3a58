"""CI's skip check (tests/check_skips.py): a skip not on tests/allowed_skips.txt fails the run."""

import os
import subprocess
import sys
from pathlib import Path

import check_skips

HERE = Path(__file__).resolve().parent


def run_pytest_with_skips(tmp_path: Path) -> Path:
    """A real pytest run of a module with one allowed and one unlisted skip; its JUnit report."""
    tests = tmp_path / "tests"
    tests.mkdir()
    (tests / "test_view.py").write_text(
        "import pytest\n"
        "def test_drawn():\n"
        "    pytest.skip('chromium is not installed (apt install chromium)')\n"
        "def test_moved():\n"
        "    pytest.skip('no colliding straight line found')\n"
        "def test_runs():\n"
        "    assert True\n")
    report = tmp_path / "report.xml"
    env = {k: v for k, v in os.environ.items() if k != "PYTEST_ADDOPTS"}  # CI's own report
    subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                    f"--junitxml={report}", "tests"], cwd=tmp_path, check=True, env=env,
                   capture_output=True, timeout=120)
    return report


def test_only_the_unlisted_skip_fails_the_run(tmp_path):
    report = run_pytest_with_skips(tmp_path)
    assert len(check_skips.skips(report)) == 2
    bad = check_skips.unexpected(report)
    assert [test for test, _ in bad] == ["tests/test_view::test_moved"]
    proc = subprocess.run([sys.executable, str(HERE / "check_skips.py"), str(report)],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 1
    assert "NOT ALLOWED: skip tests/test_view::test_moved" in proc.stdout
    assert "allowed: skip tests/test_view::test_drawn" in proc.stdout


def test_every_allowed_skip_names_what_a_machine_may_lack():
    for line in check_skips.ALLOWED.read_text().splitlines():
        if line.strip() and not line.startswith("#"):
            prefix, reason, why = (part.strip() for part in line.split("|"))
            assert prefix.startswith("tests/") and reason and why, line
