import pytest

from plem_runtime.description.loader import validate
from plem_runtime.description.discovery import discover
from plem_runtime.description.package_path import package_at


def codes(report):
    return [f.code for f in report.findings]


def check(pkg, **kw):
    return validate(str(pkg), **kw)


def test_a_rendered_package_is_clean(make_pkg):
    report = check(make_pkg())
    assert report.findings == [] and report.ok


def test_no_urdf_uses_the_spec_message(make_pkg):
    pkg = make_pkg(drop=("urdf/testbot.urdf.xacro",))
    report = check(pkg)
    f = next(f for f in report.findings if f.code == "PLEM101")
    assert f.title == "No URDF file found in package 'testbot_description'"
    assert f.what == "Auto-discovery expected exactly one .urdf.xacro file in urdf/ directory"
    assert f.why.startswith("Found 0 matching files")
    assert "urdf_file:=" in f.how


@pytest.mark.parametrize("wrong,stem", [("robot.urdf", "robot"), ("robot.xacro", "robot")])
def test_wrong_extension_says_rename(make_pkg, wrong, stem):
    pkg = make_pkg()
    (pkg / "urdf" / "testbot.urdf.xacro").rename(pkg / "urdf" / wrong)
    f = next(f for f in check(pkg).findings if f.code == "PLEM101")
    assert f"rename it to urdf/{stem}.urdf.xacro" in f.how.lower()


def test_two_urdfs_are_an_error_naming_both(make_pkg):
    pkg = make_pkg(files={"urdf/other.urdf.xacro": "<robot name='x'/>"})
    f = next(f for f in check(pkg).findings if f.code == "PLEM102")
    assert "urdf/other.urdf.xacro" in f.why and "urdf/testbot.urdf.xacro" in f.why


def test_urdf_override_replaces_discovery(make_pkg, tmp_path):
    pkg = make_pkg(files={"urdf/other.urdf.xacro": "<robot name='x'/>"})
    report = check(pkg, urdf_file=str(pkg / "urdf" / "testbot.urdf.xacro"))
    assert report.ok, codes(report)
    missing = check(pkg, urdf_file=str(tmp_path / "nope.urdf.xacro"))
    assert "PLEM110" in codes(missing)


def test_srdf_rules(make_pkg):
    pkg = make_pkg(files={"srdf/second.srdf": "<robot name='testbot'/>"})
    assert "PLEM103" in codes(check(pkg))
    pkg2 = make_pkg(name="other", srdf=False)
    files, _ = discover(package_at(pkg2))
    assert files.srdf is None


def test_srdf_xacro_is_discovered_and_expanded(make_pkg):
    pkg = make_pkg()
    text = (pkg / "srdf" / "testbot.srdf").read_text()
    (pkg / "srdf" / "testbot.srdf").unlink()
    (pkg / "srdf" / "testbot.srdf.xacro").write_text(
        text.replace('<robot name="testbot">',
                     '<robot name="testbot" xmlns:xacro="http://www.ros.org/wiki/xacro">'))
    report = check(pkg)
    assert report.ok, codes(report)
    assert report.description.srdf.group("arm") is not None


def test_srdf_override(make_pkg, tmp_path):
    pkg = make_pkg(srdf=False)
    srdf = tmp_path / "elsewhere.srdf"
    srdf.write_text('<robot name="testbot"><group name="arm"><chain base_link="link0" '
                    'tip_link="tcp"/></group></robot>')
    report = check(pkg, srdf_file=str(srdf))
    assert report.ok and report.description.srdf is not None


@pytest.mark.parametrize("content,code", [(None, "PLEM106"), ("one", "PLEM107"),
                                          ("1.0", "PLEM107"), ("2.0.0", "PLEM108"),
                                          ("1.1.0", "PLEM108")])
def test_compat_version_errors(make_pkg, content, code):
    pkg = make_pkg()
    if content is None:
        (pkg / "PLEM_COMPAT_VERSION").unlink()
    else:
        (pkg / "PLEM_COMPAT_VERSION").write_text(content)
    assert code in codes(check(pkg))


@pytest.mark.parametrize("content", ["1.0.0", "1.0.7\n", "1.0.0-rc.1"])
def test_compatible_versions(make_pkg, content):
    pkg = make_pkg(files={"PLEM_COMPAT_VERSION": content})
    assert check(pkg).ok


def test_joint_limits_required_and_near_miss_names(make_pkg):
    pkg = make_pkg()
    (pkg / "config" / "joint_limits.yaml").rename(pkg / "config" / "joint_limits.yml")
    got = codes(check(pkg))
    assert "PLEM109" in got and "PLEM111" in got


def test_ros2_control_is_checked_in_the_expanded_urdf_not_by_file_name(make_pkg):
    # the block comes from another file (a vendor macro that emits it): a warning that names
    # the Recommended Pattern and where the block came from, not an error
    pkg = make_pkg()
    (pkg / "urdf" / "testbot.ros2_control.xacro").rename(pkg / "urdf" / "inc.xacro")
    urdf = pkg / "urdf" / "testbot.urdf.xacro"
    urdf.write_text(urdf.read_text().replace("testbot.ros2_control.xacro", "inc.xacro"))
    report = check(pkg)
    assert report.ok and codes(report) == ["PLEM104"]
    f = report.findings[0]
    assert f.severity.value == "warning" and "Recommended Pattern" in f.title
    assert "urdf/inc.xacro:" in f.why
    # an empty file of the right name satisfies nothing: the expanded URDF has no block
    pkg2 = make_pkg(name="two")
    (pkg2 / "urdf" / "two.ros2_control.xacro").write_text("<robot/>")
    urdf2 = pkg2 / "urdf" / "two.urdf.xacro"
    text = urdf2.read_text()
    urdf2.write_text(text[:text.index("  <xacro:two_ros2_control")] + "</robot>\n"
                     if "<xacro:two_ros2_control" in text else text)
    got = check(pkg2)
    assert not got.ok and "PLEM205" in codes(got)
    # a ros2_control xacro that the URDF never includes
    pkg3 = make_pkg(name="three")
    (pkg3 / "urdf" / "three.ros2_control.xacro").rename(pkg3 / "urdf" / "inc.xacro")
    (pkg3 / "urdf" / "three.ros2_control.xacro").write_text("<robot/>")
    urdf3 = pkg3 / "urdf" / "three.urdf.xacro"
    urdf3.write_text(urdf3.read_text().replace("three.ros2_control.xacro", "inc.xacro"))
    assert "PLEM105" in codes(check(pkg3))
