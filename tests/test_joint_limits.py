import math

import pytest

from plem_runtime.description.loader import validate

SPEC_FORM = """joint_limits:
""" + "".join(f"""  joint{i}:
    has_position_limits: true
    min_position: -3.0
    max_position: 3.0
    max_velocity: 2.0
    max_acceleration: 5.0
    max_jerk: 50.0
""" for i in range(6))

ROS2_FORM = """joint_limits:
""" + "".join(f"""  joint{i}:
    has_position_limits: true
    has_velocity_limits: true
    has_acceleration_limits: true
    has_jerk_limits: true
    has_effort_limits: true
    min_position: !degrees -170.0
    max_position: !degrees 170.0
    max_velocity: !degrees 120
    max_acceleration: 4.0
    max_jerk: 40.0
    max_effort: 50.0
""" for i in range(6))


def report(make_pkg, text, **kw):
    return validate(str(make_pkg(files={"config/joint_limits.yaml": text}, **kw)))


def find(rep, code):
    return [f for f in rep.findings if f.code == code]


def test_spec_form_is_accepted(make_pkg):
    rep = report(make_pkg, SPEC_FORM)
    assert rep.ok and not rep.findings
    lim = rep.description.limits["joint0"]
    assert (lim.min_position, lim.max_position, lim.max_velocity, lim.max_jerk) == \
        (-3.0, 3.0, 2.0, 50.0)


def test_ros2_form_with_degrees(make_pkg):
    rep = report(make_pkg, ROS2_FORM)
    assert rep.ok and not rep.findings, [f.title for f in rep.findings]
    lim = rep.description.limits["joint3"]
    assert math.isclose(lim.max_position, math.radians(170))
    assert math.isclose(lim.max_velocity, math.radians(120))
    assert lim.max_effort == 50.0


def test_a_false_flag_ignores_the_value_and_warns(make_pkg):
    text = SPEC_FORM.replace("    max_velocity: 2.0\n",
                             "    has_velocity_limits: false\n    max_velocity: 0.5\n", 1)
    rep = report(make_pkg, text)
    warn = find(rep, "PLEM307")
    assert len(warn) == 1 and "joint0" in warn[0].title and warn[0].line == 7
    # ROS2's rule: the URDF's velocity stands (150 deg/s on the Indy7 joint0)
    assert math.isclose(rep.description.limits["joint0"].max_velocity, math.radians(150),
                        rel_tol=1e-6)


def test_missing_and_extra_entries(make_pkg):
    text = SPEC_FORM.replace("  joint5:", "  joint9:")
    rep = report(make_pkg, text)
    assert [f.title for f in find(rep, "PLEM302")] == \
        ["joint_limits.yaml has no entry for joint 'joint5'"]
    extra = find(rep, "PLEM303")
    assert len(extra) == 1 and "joint9" in extra[0].title and "joint5" in extra[0].how


def test_entry_for_a_fixed_joint_is_extra(make_pkg):
    rep = report(make_pkg, SPEC_FORM + "  tcp_joint:\n    max_velocity: 1.0\n")
    assert "fixed joint" in find(rep, "PLEM303")[0].why


@pytest.mark.parametrize("bad", ["max_velocity: 0", "max_velocity: -1.0", "max_jerk: -5",
                                 "max_acceleration: fast", "max_velocity: .nan",
                                 "max_velocity: true"])
def test_limits_must_be_positive_numbers(make_pkg, bad):
    key = bad.split(":")[0]
    text = SPEC_FORM.replace(f"    {key}: ", f"    {bad}\n    _old_{key}: ", 1)
    rep = report(make_pkg, text)
    assert find(rep, "PLEM304"), [f.code for f in rep.findings]
    assert not rep.ok


def test_min_must_be_below_max(make_pkg):
    text = SPEC_FORM.replace("    min_position: -3.0\n", "    min_position: 3.0\n", 1)
    rep = report(make_pkg, text)
    f = find(rep, "PLEM305")
    assert f and "joint0" in f[0].title and f[0].line == 4


def test_a_joint_with_no_position_range_has_its_own_code(make_pkg):
    """An empty range (min not below max) is PLEM305; no range at all is PLEM313."""
    text = SPEC_FORM.replace("    min_position: -3.0\n    max_position: 3.0\n", "", 1)
    pkg = make_pkg(files={"config/joint_limits.yaml": text})
    urdf = next((pkg / "urdf").glob("*.urdf.xacro"))
    old = '<limit lower="-3.054326" upper="3.054326" velocity="2.617994"'
    assert old in urdf.read_text()
    urdf.write_text(urdf.read_text().replace(old, '<limit velocity="2.617994"', 1))
    rep = validate(str(pkg))
    f = find(rep, "PLEM313")
    assert [x.title for x in f] == ["Joint 'joint0' has no position range"], \
        [(x.code, x.title) for x in rep.findings]
    assert f[0].line == 2 and not find(rep, "PLEM305") and not rep.ok


def test_wider_than_urdf_warns(make_pkg):
    text = SPEC_FORM.replace("min_position: -3.0", "min_position: -3.5", 1)
    rep = report(make_pkg, text)
    assert rep.ok and find(rep, "PLEM306")


def test_missing_acceleration_and_jerk_are_derived_with_a_warning(make_pkg):
    text = SPEC_FORM.replace("    max_acceleration: 5.0\n    max_jerk: 50.0\n", "", 1)
    rep = report(make_pkg, text)
    assert rep.ok
    assert find(rep, "PLEM309")
    lim = rep.description.limits["joint0"]
    assert lim.max_acceleration == 4.0 and lim.max_jerk == 40.0
    assert lim.derived == ("max_acceleration", "max_jerk")


def test_typo_keys_are_reported_with_a_suggestion(make_pkg):
    text = SPEC_FORM.replace("max_velocity: 2.0", "max_velocty: 2.0", 1)
    rep = report(make_pkg, text)
    f = find(rep, "PLEM310")
    assert f and "max_velocity" in f[0].how


def test_vendor_format_gets_a_conversion_hint(make_pkg):
    rep = report(make_pkg, "joint0:\n  limit:\n    lower: -1\n    upper: 1\n")
    f = find(rep, "PLEM301")
    assert f and "min_position: <lower>" in f[0].how


@pytest.mark.parametrize("text", ["", "just a string", "joint_limits: [1, 2]",
                                  "joint_limits:\n  joint0: 5\n", "a: [unclosed"])
def test_malformed_yaml_is_a_finding(make_pkg, text):
    rep = report(make_pkg, text)
    assert find(rep, "PLEM301") and not rep.ok


def test_only_a_missing_jerk_says_only_jerk_was_derived(make_pkg):
    text = SPEC_FORM.replace("    max_jerk: 50.0\n", "", 1)
    rep = report(make_pkg, text)
    f, = [x for x in find(rep, "PLEM309") if "joint0" in x.title]
    assert f.title == "Joint 'joint0' has no max_jerk"
    assert "max_jerk = the given max_acceleration / 0.1 s = 50" in f.why
    assert "max_acceleration =" not in f.why  # it was given, not derived


def test_extra_joint_suggests_only_a_joint_without_an_entry(make_pkg):
    extra = SPEC_FORM + "  joint6:\n    max_velocity: 1.0\n"
    f, = find(report(make_pkg, extra), "PLEM303")
    assert "Did you mean" not in f.how  # joint0..joint5 all have their own entries
    renamed = SPEC_FORM.replace("  joint5:", "  joint_5:", 1)
    f, = find(report(make_pkg, renamed), "PLEM303")
    assert "Did you mean 'joint5'?" in f.how  # joint5 has none: the likely typo


def test_a_duplicate_joint_entry_is_an_error_naming_both_lines(make_pkg):
    """PyYAML keeps the last of two equal keys: a second joint0 entry loosened its velocity
    to 100 with 0 findings (issue 18)."""
    text = SPEC_FORM + "  joint0:\n    max_velocity: 100.0\n"
    rep = report(make_pkg, text)
    assert not rep.ok
    f = find(rep, "PLEM301")
    assert f and f[0].line == 44 and "lines 2 and 44" in f[0].render(), f[0].render()


def test_a_duplicate_key_anywhere_in_a_config_is_an_error(make_pkg):
    text = SPEC_FORM.replace("    max_velocity: 2.0\n", "    max_velocity: 2.0\n"
                             "    max_velocity: 9.0\n", 1)
    rep = report(make_pkg, text)
    f = find(rep, "PLEM301")
    assert f and "'max_velocity' is given twice" in f[0].render() and f[0].line == 7
    pkg = make_pkg(files={"config/kinematics.yaml": "arm:\n  kinematics_solver_timeout: "
                                                    "0.05\n  kinematics_solver_timeout: 5\n"})
    rep = validate(str(pkg))
    assert [f.line for f in rep.findings if f.code == "PLEM601"] == [3]


def test_a_looser_yaml_limit_is_a_finding_and_the_stricter_applies(make_pkg):
    # the fixture's URDF: velocity 2.617994 (150 deg/s), range [-3.0543, 3.0543]
    text = SPEC_FORM.replace("    max_velocity: 2.0\n", "    max_velocity: 100.0\n", 1) \
        .replace("    min_position: -3.0\n", "    min_position: -3.5\n", 1)
    rep = report(make_pkg, text)
    assert rep.ok  # warnings: the package still runs, on the stricter limits
    lim = rep.description.limits["joint0"]
    urdf = rep.description.model.joints["joint0"]
    assert lim.max_velocity == urdf.velocity < 100.0
    assert lim.min_position == urdf.lower and lim.max_position == 3.0
    assert lim.sources["velocity"] == "urdf"
    assert lim.sources["position"] == "urdf+joint_limits.yaml"
    assert lim.sources["acceleration"] == "joint_limits.yaml"
    f = find(rep, "PLEM312")
    assert f and f[0].line == 6 and "100" in f[0].render() and "stricter" in f[0].render()
    assert find(rep, "PLEM306")
    # a tighter YAML value wins, as before
    assert rep.description.limits["joint1"].max_velocity == 2.0
    assert rep.description.limits["joint1"].sources["velocity"] == "joint_limits.yaml"


@pytest.mark.parametrize("config", ["joint_limits.yaml", "kinematics.yaml"])
def test_a_control_character_is_a_finding_with_its_line(make_pkg, config):
    import json

    from conftest import run_plem

    pkg = make_pkg()
    path = pkg / "config" / config
    if not path.exists():
        path.write_text("arm:\n  kinematics_solver_timeout: 0.05\n")
    path.write_bytes(path.read_bytes() + b"\x07")
    lines = path.read_text().count("\n") + 1
    proc = run_plem("validate-description", str(pkg), "--json")
    assert proc.returncode == 1 and "Traceback" not in proc.stderr, proc.stderr
    doc = json.loads(proc.stdout)
    bad = [f for f in doc["findings"] if f["severity"] == "error"]
    assert bad and "#x0007" in bad[0]["why"] and bad[0]["line"] == lines, bad
    human = run_plem("validate-description", str(pkg))
    assert human.returncode == 1 and "Internal error" not in human.stdout + human.stderr
    assert "control character" in human.stdout + human.stderr
