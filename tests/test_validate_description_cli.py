"""`plem validate-description` as a real process: output format, JSON, exit codes, and
hostile input that must never produce a traceback."""

import json
import os

import pytest

from conftest import run_plem

BUILTINS = ["wim_description", "indy7_v2_description", "indy12_v2_description",
            "indyrp2_description", "indyrp2_v2_description"]


def no_traceback(proc):
    assert "Traceback" not in proc.stderr + proc.stdout, proc.stderr


def test_version():
    proc = run_plem("--version")
    assert proc.returncode == 0
    assert "plem-runtime 0.1.0" in proc.stdout and "Protocol 1.0.0" in proc.stdout


@pytest.mark.parametrize("name", BUILTINS)
def test_builtins_validate_with_zero_findings(name):
    proc = run_plem("validate-description", name)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert f"{name}: 0 errors, 0 warnings" in proc.stdout


def test_json_output_has_stable_codes(make_pkg):
    pkg = make_pkg(drop=("PLEM_COMPAT_VERSION",))
    proc = run_plem("validate-description", str(pkg), "--json")
    assert proc.returncode == 1
    doc = json.loads(proc.stdout)
    assert doc["ok"] is False and doc["errors"] == 1
    f, = doc["findings"]
    assert f["code"] == "PLEM106" and f["severity"] == "error"
    assert set(f) >= {"title", "what", "why", "how", "file", "line"}
    assert doc["model"]["dof"] == 6


def test_json_names_the_package_path_when_the_urdf_fails(make_pkg):
    pkg = make_pkg(files={"urdf/testbot.urdf.xacro": "<robot name='x'><link></robot>"})
    doc = json.loads(run_plem("validate-description", str(pkg), "--json").stdout)
    assert doc["ok"] is False and doc["model"] is None
    assert doc["path"] == str(pkg)


def test_human_output_is_the_spec_format(make_pkg):
    pkg = make_pkg(drop=("urdf/testbot.urdf.xacro",))
    proc = run_plem("validate-description", str(pkg))
    assert proc.returncode == 1
    lines = proc.stdout.splitlines()
    assert lines[0] == "ERROR: No URDF file found in package 'testbot_description'"
    assert lines[1].startswith("  WHAT: ") and lines[2].startswith("  WHY: ")
    assert lines[3].startswith("  HOW: ")
    assert lines[-1].startswith("testbot_description: 1 error, 0 warnings")


def test_every_finding_is_reported_not_only_the_first(make_pkg):
    pkg = make_pkg(drop=("PLEM_COMPAT_VERSION",),
                   files={"config/controllers.yaml": "[1]", "config/kinematics.yaml": "x: 1"})
    proc = run_plem("validate-description", str(pkg), "--json")
    got = {f["code"] for f in json.loads(proc.stdout)["findings"]}
    assert {"PLEM106", "PLEM401", "PLEM601"} <= got


def test_warnings_pass_unless_strict(make_pkg):
    pkg = make_pkg(files={"config/kinematics.yaml": "arm: {}\nother: {}\n"})
    assert run_plem("validate-description", str(pkg)).returncode == 1
    pkg2 = make_pkg(name="warn", srdf=False, files={"config/kinematics.yaml": "arm: {}\n"})
    assert run_plem("validate-description", str(pkg2)).returncode == 0
    assert run_plem("validate-description", str(pkg2), "--strict").returncode == 1


def test_ros_style_overrides_and_bad_usage(make_pkg):
    pkg = make_pkg()
    urdf = pkg / "urdf" / "testbot.urdf.xacro"
    assert run_plem("validate-description", str(pkg), f"urdf_file:={urdf}").returncode == 0
    for args in (["--nope"], [str(pkg), "urdf_fil:=x"], [], [str(pkg), "stray"]):
        proc = run_plem("validate-description", *args)
        assert proc.returncode == 2, args
        assert "WHAT:" in proc.stderr and "HOW:" in proc.stderr
        no_traceback(proc)
    assert "urdf_file:=" in run_plem("validate-description", str(pkg), "urdf_fil:=x").stderr


def test_unknown_package_suggests(tmp_path):
    proc = run_plem("validate-description", "wim_descripton")
    assert proc.returncode == 1 and "wim_description" in proc.stdout
    no_traceback(proc)


def test_list_codes():
    proc = run_plem("validate-description", "--list-codes")
    assert proc.returncode == 0 and "PLEM101  error" in proc.stdout


HOSTILE = {
    "malformed xml": {"urdf/testbot.urdf.xacro": "<robot><link></robot"},
    "binary urdf": {"urdf/testbot.urdf.xacro": "\x00\x01\x02\xff" * 100},
    "empty urdf": {"urdf/testbot.urdf.xacro": ""},
    "not a robot": {"urdf/testbot.urdf.xacro": "<html/>"},
    "empty limits": {"config/joint_limits.yaml": ""},
    "binary limits": {"config/joint_limits.yaml": "\x00\x89PNG\x1a" * 50},
    "yaml bomb": {"config/joint_limits.yaml":
                  'a: &a ["x","x","x","x","x","x","x","x","x"]\n' + "".join(
                      f'{c}: &{c} [*{p},*{p},*{p},*{p},*{p},*{p},*{p},*{p},*{p}]\n'
                      for p, c in zip("abcdefgh", "bcdefghi")) + "joint_limits: *i\n"},
    "xml bomb srdf": {"srdf/testbot.srdf":
                      '<?xml version="1.0"?><!DOCTYPE r [<!ENTITY a "aaaaaaaaaa">'
                      + "".join(f'<!ENTITY {c} "{("&" + p + ";") * 10}">'
                                for p, c in zip("abcdefgh", "bcdefghi"))
                      + ']><robot name="testbot">&i;</robot>'},
    "empty srdf": {"srdf/testbot.srdf": ""},
    "empty version": {"PLEM_COMPAT_VERSION": ""},
    "binary version": {"PLEM_COMPAT_VERSION": "\xff\xfe\x00"},
    "bad package.xml": {"package.xml": "<package><name>"},
    "recursive macro": {"urdf/testbot.urdf.xacro":
                        '<robot name="r" xmlns:xacro="http://www.ros.org/wiki/xacro">'
                        '<xacro:macro name="m"><xacro:m/></xacro:macro><xacro:m/></robot>'},
    "eval junk": {"urdf/testbot.urdf.xacro":
                  '<robot name="r" xmlns:xacro="http://www.ros.org/wiki/xacro">'
                  '<link name="${__import__(\'os\')}"/></robot>'},
}


@pytest.mark.parametrize("case", sorted(HOSTILE))
def test_hostile_input_never_tracebacks(make_pkg, case):
    pkg = make_pkg(files=HOSTILE[case])
    proc = run_plem("validate-description", str(pkg), "--json", timeout=60)
    no_traceback(proc)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert json.loads(proc.stdout)["errors"] >= 1 or "ERROR" in proc.stderr


def test_symlink_loops(make_pkg):
    pkg = make_pkg()
    (pkg / "config" / "joint_limits.yaml").unlink()
    (pkg / "config" / "joint_limits.yaml").symlink_to(pkg / "config" / "joint_limits.yaml")
    (pkg / "urdf" / "loop").symlink_to(pkg / "urdf")
    (pkg / "srdf").rename(pkg / "srdf_real")
    (pkg / "srdf").symlink_to(pkg / "srdf")
    proc = run_plem("validate-description", str(pkg))
    no_traceback(proc)
    assert proc.returncode == 1


def test_unreadable_file(make_pkg):
    """A file that exists but cannot be read. As root, chmod does not stop reads, so the
    files are links to /proc/self/mem, which every read fails on (EIO) even for root."""
    pkg = make_pkg()
    for rel in ("config/joint_limits.yaml", "srdf/testbot.srdf", "PLEM_COMPAT_VERSION"):
        path = pkg / rel
        if os.geteuid() == 0:
            path.unlink()
            path.symlink_to("/proc/self/mem")
        else:
            path.chmod(0)
    proc = run_plem("validate-description", str(pkg))
    no_traceback(proc)
    assert proc.returncode == 1
    for rel in ("config/joint_limits.yaml", "srdf/testbot.srdf", "PLEM_COMPAT_VERSION"):
        assert f"WHERE: {rel}" in proc.stdout, proc.stdout


# a package of thousands of joints (issue 28, item 9) --------------------------------------
def many_joints(make_pkg, n):
    """A rendered package with ``n`` more actuated joints, declared nowhere else: 2n + 1
    errors (ros2_control, joint_limits and the DOF)."""
    pkg = make_pkg()
    urdf = pkg / "urdf" / "testbot.urdf.xacro"
    parent, extra = "tcp", []
    for i in range(n):
        extra.append(f'<link name="${{prefix}}x{i}"/><joint name="${{prefix}}xj{i}" '
                     f'type="revolute"><parent link="${{prefix}}{parent}"/>'
                     f'<child link="${{prefix}}x{i}"/><axis xyz="0 0 1"/>'
                     '<limit lower="-1" upper="1" velocity="1" effort="1"/></joint>')
        parent = f"x{i}"
    text = urdf.read_text()
    urdf.write_text(text.replace("  <xacro:include", "\n".join(extra) + "\n  <xacro:include", 1))
    return pkg


def test_thousands_of_findings_are_capped_and_counted(make_pkg):
    """10,000 joints printed 20,001 findings (7.8 MB), every joint in the summary line."""
    pkg = many_joints(make_pkg, 2000)
    proc = run_plem("validate-description", str(pkg), timeout=120)
    assert proc.returncode == 1
    no_traceback(proc)
    out = proc.stdout
    assert len(out) < 40_000, len(out)
    assert out.count("\nERROR: ") + out.startswith("ERROR: ") == 50
    # the one DOF error is not hidden behind thousands of the others
    assert "CODE: PLEM211" in out and "CODE: PLEM302" in out and "CODE: PLEM208" in out
    assert "... and 3951 more findings not shown (1999 PLEM302, 1952 PLEM208): " \
           "--max-findings 0 prints them all, --json lists them" in out
    summary = out.strip().splitlines()[-1]
    assert summary.startswith("testbot_description: 4001 errors, 0 warnings (2006 DOF: ")
    assert "xj3 and 1996 more; SRDF)" in summary and len(summary) < 200
    every = run_plem("validate-description", str(pkg), "--max-findings", "0", timeout=120)
    assert every.stdout.count("CODE: PLEM") == 4001
    doc = json.loads(run_plem("validate-description", str(pkg), "--json", timeout=120).stdout)
    assert len(doc["findings"]) == 4001 and len(doc["model"]["joints"]) == 2006
    bad = run_plem("validate-description", str(pkg), "--max-findings", "-1")
    assert bad.returncode == 2 and "WHAT:" in bad.stderr


def test_a_launch_of_thousands_of_errors_prints_twenty(make_pkg, tmp_path):
    import subprocess
    import sys

    from conftest import clean_env

    pkg = many_joints(make_pkg, 2000)
    proc = subprocess.run([sys.executable, "-m", "plem_runtime.cli.launch_command",
                           f"description_package:={pkg}", "--print"], capture_output=True,
                          text=True, timeout=120,
                          env=clean_env(PLEM_LAUNCH_ROOT=str(tmp_path / "root")))
    assert proc.returncode == 1
    no_traceback(proc)
    assert proc.stderr.count("CODE: PLEM") == 20 and len(proc.stderr) < 20_000
    assert "CODE: PLEM211" in proc.stderr
    assert "... and 3981 more errors not shown: `plem validate-description <package> " \
           "--max-findings 0` prints them all" in proc.stderr


def test_a_finding_lists_ten_names_at_most():
    from plem_runtime.description.findings import listed

    assert listed(["a", "b"]) == "a, b"
    assert listed(range(12)) == "0, 1, 2, 3, 4, 5, 6, 7, 8, 9 and 2 more"
