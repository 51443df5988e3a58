"""The description cache (plem_runtime.description.description_cache): a relaunch of an
unchanged package hits, any change to what the load read misses, and an entry that another
user could have written, or that is corrupt, is named and not used."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import msgspec
import pytest

from conftest import write_package
from plem_runtime.description import description_cache
from plem_runtime.launch.arguments import from_bringup, parse
from plem_runtime.launch.bringups import integrated, registry
from plem_runtime.launch.resolve import resolve

VENDOR = {
    "package.xml": "<package format=\"3\"><name>vendorbits</name><version>1.0.0</version>"
                   "</package>\n",
    "urdf/extra.xacro": "<robot xmlns:xacro=\"http://www.ros.org/wiki/xacro\">\n"
                        "  <xacro:property name=\"vendor_pad\" value=\"0.0\"/>\n</robot>\n",
    "config/params.yaml": "pad: 0.0\n",
}
INCLUDE = ('  <xacro:include filename="$(find vendorbits)/urdf/extra.xacro"/>\n'
           '  <xacro:property name="vendor_params" '
           'value="${xacro.load_yaml(\'$(find vendorbits)/config/params.yaml\')}"/>\n'
           '  <xacro:if value="${vendor_params[\'pad\'] >= 0}"></xacro:if>\n')  # read now


@pytest.fixture
def setup(make_pkg, tmp_path, monkeypatch):
    """A package that includes a vendor's xacro and loads its YAML, on the package path,
    with a private launch root of its own."""
    pkg = make_pkg()
    vendor = tmp_path / "vendor" / "vendorbits"
    write_package(vendor, VENDOR)
    urdf = pkg / "urdf" / "testbot.urdf.xacro"
    text = urdf.read_text()
    at = text.index("<xacro:arg")
    urdf.write_text(text[:at] + INCLUDE.lstrip() + "  " + text[at:])
    root = tmp_path / "launch_root"
    root.mkdir(mode=0o700)
    monkeypatch.setenv("PLEM_LAUNCH_ROOT", str(root))
    monkeypatch.setenv("PLEM_PACKAGE_PATH", f"{pkg.parent}:{vendor.parent}")
    return pkg, vendor, root


def launch(*argv: str):
    args = parse(["description_package:=testbot_description", "bridge:=false", *argv],
                 from_bringup(integrated(), registry()))
    return resolve(args)


def status(res) -> str:
    lines = [n for n in res.cache if "description cache: hit" in n or
             "description cache: miss" in n]
    assert len(lines) == 1, res.cache
    return "hit" if "cache: hit" in lines[0] else "miss"


def comparable(res):
    """The plan without where this launch's folder is, the generated files' text, the
    INFO lines and the warnings."""
    p = res.plan
    texts = {name: Path(getattr(p, name)).read_text()
             for name in ("urdf_file", "srdf_file", "kinematics_file", "controllers_file")
             if getattr(p, name)}
    plan = msgspec.structs.replace(p, launch_dir=None, urdf_file=None, srdf_file=None,
                                   kinematics_file=None, controllers_file=None)
    return plan, texts, res.info, res.warnings, res.simulated


def test_a_relaunch_of_an_unchanged_package_hits_and_gives_what_a_miss_gives(setup):
    pkg, _, _ = setup
    (pkg / "config" / "controllers_old.yaml").write_text("# a near miss: warned about\n")
    first = launch()
    second = launch()
    assert (status(first), status(second)) == ("miss", "hit")
    assert first.warnings, "the package was meant to have a warning to compare"
    assert comparable(first) == comparable(second)
    assert description_cache.STATS["hit"] >= 1


def _edit(path: Path, old: str, new: str) -> None:
    text = path.read_text()
    assert old in text, (path, old)
    path.write_text(text.replace(old, new, 1))


CHANGES = {
    "the vendor's included xacro": lambda pkg, vendor: _edit(
        vendor / "urdf" / "extra.xacro", 'value="0.0"', 'value="0.1"'),
    "the vendor's yaml (xacro.load_yaml)": lambda pkg, vendor: _edit(
        vendor / "config" / "params.yaml", "0.0", "0.2"),
    "the package's ros2_control xacro": lambda pkg, vendor: (
        pkg / "urdf" / "testbot.ros2_control.xacro").write_text(
        (pkg / "urdf" / "testbot.ros2_control.xacro").read_text() + "\n<!-- edited -->\n"),
    "the SRDF": lambda pkg, vendor: (pkg / "srdf" / "testbot.srdf").write_text(
        (pkg / "srdf" / "testbot.srdf").read_text() + "\n<!-- edited -->\n"),
    "a file added to the package": lambda pkg, vendor: (pkg / "config" / "new.yaml")
    .write_text("a: 1\n"),
}


@pytest.mark.parametrize("change", list(CHANGES))
def test_a_change_to_any_file_read_misses(setup, change):
    pkg, vendor, _ = setup
    launch()
    assert status(launch()) == "hit"
    CHANGES[change](pkg, vendor)
    assert status(launch()) == "miss"
    assert status(launch()) == "hit"  # and is cached again


def test_a_changed_joint_limits_yaml_misses_and_its_limits_are_used(setup):
    pkg, _, _ = setup
    launch()
    before = launch()
    assert status(before) == "hit"
    limits = pkg / "config" / "joint_limits.yaml"
    text = limits.read_text()
    at = text.index("max_velocity:")
    end = text.index("\n", at)
    limits.write_text(text[:at] + "max_velocity: 0.123" + text[end:])
    after = launch()
    assert status(after) == "miss"
    assert 0.123 in [j.max_velocity for j in after.plan.joints]
    assert 0.123 not in [j.max_velocity for j in before.plan.joints]


@pytest.mark.parametrize("argument", ["use_mock_hardware:=true", "srdf_file:=OTHER"])
def test_an_argument_that_reaches_the_description_misses(setup, argument, tmp_path):
    pkg, _, _ = setup
    if argument == "srdf_file:=OTHER":
        other = tmp_path / "other.srdf"
        shutil.copy(pkg / "srdf" / "testbot.srdf", other)
        argument = f"srdf_file:={other}"
    launch()
    assert status(launch()) == "hit"
    assert status(launch(argument)) == "miss"
    assert status(launch(argument)) == "hit"
    assert status(launch()) == "hit"  # each argument has its own entry


def _entry(root: Path) -> Path:
    (entry,) = description_cache.folder(root).glob("description_*.pickle")
    return entry


def test_an_entry_another_user_wrote_is_not_trusted(setup):
    _, _, root = setup
    launch()
    os.chown(_entry(root), 4321, 4321)
    res = launch()
    assert status(res) == "miss"
    assert any(n.startswith("WARNING: description cache") and "another user" in n
               for n in res.cache), res.cache


def test_an_entry_in_a_group_writable_folder_is_not_trusted(setup):
    _, _, root = setup
    launch()
    description_cache.folder(root).chmod(0o770)
    res = launch()
    assert status(res) == "miss"
    assert any(n.startswith("WARNING: description cache") and "another user" in n
               for n in res.cache), res.cache
    assert any("not written" in n for n in res.cache), res.cache


def test_a_corrupt_entry_is_ignored_with_a_warning(setup):
    _, _, root = setup
    launch()
    _entry(root).write_text("not a pickle at all\n")
    res = launch()
    assert status(res) == "miss"
    assert any(n.startswith("WARNING: description cache") and "corrupt" in n
               for n in res.cache), res.cache
    assert status(launch()) == "hit"  # rewritten


def test_a_relative_srdf_file_names_the_file_in_this_working_directory(setup, tmp_path,
                                                                       monkeypatch):
    pkg, _, _ = setup
    for name, note in (("a", "<!-- a -->"), ("b", "<!-- b -->")):
        (tmp_path / name).mkdir()
        (tmp_path / name / "robot.srdf").write_text(
            (pkg / "srdf" / "testbot.srdf").read_text() + note)
    monkeypatch.chdir(tmp_path / "a")
    launch("srdf_file:=robot.srdf")
    assert status(launch("srdf_file:=robot.srdf")) == "hit"
    monkeypatch.chdir(tmp_path / "b")
    res = launch("srdf_file:=robot.srdf")
    assert status(res) == "miss"
    assert "<!-- b -->" in Path(res.plan.srdf_file).read_text()
