"""The URDF model's graph and its mimic joints (issue 28, items 5 and 8): a kinematic loop is
a finding, never a hang, and every walk of the tree is bounded; mimic joints are checked."""

import resource
import subprocess
import sys
import textwrap

import pytest

from conftest import clean_env, run_plem
from plem_runtime.description.loader import validate

URDF = "urdf/testbot.urdf.xacro"
#: A second parent for link3: link3 -> link4 -> link5 -> link3.
LOOP = ('<joint name="${prefix}loop" type="fixed"><parent link="${prefix}link5"/>'
        '<child link="${prefix}link3"/></joint>')


def edit(pkg, rel, old, new):
    path = pkg / rel
    text = path.read_text()
    assert old in text, f"{old!r} not in {rel}"
    path.write_text(text.replace(old, new, 1))


def bounded():
    """A child's memory is capped at 2 GiB: a walk round a loop grew 50 MB/s."""
    resource.setrlimit(resource.RLIMIT_AS, (2 << 30, 2 << 30))


@pytest.mark.parametrize("srdf", [True, False])
def test_a_kinematic_loop_is_a_finding_with_or_without_an_srdf(make_pkg, srdf):
    """With the SRDF, the validator hung in urdf_model.chain (from loader._check_srdf)."""
    pkg = make_pkg(srdf=srdf)
    edit(pkg, URDF, "  <xacro:include", LOOP + "\n  <xacro:include")
    proc = run_plem("validate-description", str(pkg), timeout=60, preexec_fn=bounded)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert "Traceback" not in proc.stdout + proc.stderr
    assert "Link 'link3' has two parent joints" in proc.stdout
    assert "closing the kinematic loop link3 -> link4 -> link5 -> link3" in proc.stdout
    # what the loop made of the tree is not reported as the package's fault
    assert "PLEM303" not in proc.stdout and "PLEM211" not in proc.stdout, proc.stdout


WALKS = textwrap.dedent("""
    from plem_runtime.description.srdf import parse_srdf, group_chain
    from plem_runtime.description.urdf_model import Joint, Link, RobotModel
    from plem_runtime.motion.collision import TreeFK

    # a model built by hand with a loop (parse_urdf refuses one): a -> b -> c -> b
    joints = {n: Joint(name=n, type="revolute", parent=p, child=c, axis=(0.0, 0.0, 1.0))
              for n, p, c in (("j1", "a", "b"), ("j2", "b", "c"), ("j3", "c", "b"))}
    model = RobotModel(name="loop", links={n: Link(name=n) for n in "abc"}, joints=joints,
                       root_link="a", actuated=("j1", "j2", "j3"))
    assert model.chain("a", "c") is None
    assert model.chain("a", "b") is None
    srdf, _ = parse_srdf('<robot name="loop"><group name="g"><joint name="j1"/>'
                         '<joint name="j2"/><joint name="j3"/></group></robot>')
    assert isinstance(group_chain(srdf, model, "g"), (str, tuple))
    TreeFK(model)
    print("bounded")
""")


def test_every_walk_of_the_tree_is_bounded():
    proc = subprocess.run([sys.executable, "-c", WALKS], capture_output=True, text=True,
                          timeout=60, env=clean_env(), preexec_fn=bounded)
    assert proc.returncode == 0 and "bounded" in proc.stdout, proc.stderr[-2000:]


def test_a_loop_in_the_parsed_urdf_names_its_links(make_pkg):
    pkg = make_pkg(srdf=False)
    edit(pkg, URDF, "  <xacro:include", LOOP + "\n  <xacro:include")
    rep = validate(str(pkg))
    assert rep.description is None and not rep.ok
    f, = [f for f in rep.findings if f.code == "PLEM204"]
    assert "'joint2' and 'loop'" in f.why and f.file == URDF


# mimic joints (item 8) ----------------------------------------------------------------------
def mimic(name, parent, target, multiplier="1", offset="0"):
    """A prismatic finger below ``parent``, mimicking ``target``."""
    return (f'<link name="${{prefix}}{name}"/><joint name="${{prefix}}{name}_joint" '
            f'type="prismatic"><parent link="${{prefix}}{parent}"/>'
            f'<child link="${{prefix}}{name}"/><axis xyz="0 1 0"/>'
            f'<mimic joint="${{prefix}}{target}" multiplier="{multiplier}" offset="{offset}"/>'
            '<limit lower="0" upper="0.04" velocity="0.1" effort="10"/></joint>')


def mimic_findings(make_pkg, *joints):
    pkg = make_pkg()
    edit(pkg, URDF, "  <xacro:include", "".join(joints) + "\n  <xacro:include")
    rep = validate(str(pkg))
    return rep, [f for f in rep.findings if f.code in ("PLEM215", "PLEM216", "PLEM217")]


@pytest.mark.parametrize("multiplier,offset,fragment", [
    ("1e308", "0", "multiplier 1e+308"), ("-101", "0", "multiplier -101"),
    ("1", "1e300", "offset 1e+300"), ("1", "-100.5", "offset -100.5"),
])
def test_an_absurd_mimic_multiplier_or_offset_is_an_error(make_pkg, multiplier, offset,
                                                          fragment):
    """1e308 passed, and robot_state_publisher's tf then failed with a math domain error."""
    rep, found = mimic_findings(make_pkg, mimic("finger", "tcp", "joint5", multiplier, offset))
    f, = found
    assert f.code == "PLEM215" and not rep.ok and fragment in f.why, f.why
    assert "finger_joint" in f.title and f.file == URDF and f.line is not None


def test_a_sane_mimic_passes(make_pkg):
    rep, found = mimic_findings(make_pkg, mimic("finger", "tcp", "joint5", "-100", "100"))
    assert rep.ok and found == [], [f.title for f in rep.findings]


def test_a_mimic_of_a_missing_or_fixed_joint_is_an_error(make_pkg):
    rep, found = mimic_findings(make_pkg, mimic("finger", "tcp", "no_such_joint"),
                                mimic("other", "tcp", "tcp_joint"))
    assert not rep.ok
    assert {(f.code, f.title) for f in found} == {
        ("PLEM216", "Mimic joint 'finger_joint' mimics 'no_such_joint', which is not a joint"),
        ("PLEM216", "Mimic joint 'other_joint' mimics 'tcp_joint', which does not move")}


def test_a_mimic_cycle_is_an_error(make_pkg):
    rep, found = mimic_findings(make_pkg, mimic("a", "tcp", "b_joint"),
                                mimic("b", "tcp", "c_joint"), mimic("c", "tcp", "a_joint"))
    assert not rep.ok and found and all(f.code == "PLEM216" for f in found)
    assert any("a_joint -> b_joint -> c_joint -> a_joint" in f.why for f in found), \
        [f.why for f in found]


def test_a_mimic_of_a_mimic_is_resolved_with_a_warning(make_pkg):
    """As MoveIt resolves it: the finger's position is composed down to the joint that
    moves, so its frame is on /tf (it vanished)."""
    rep, found = mimic_findings(make_pkg, mimic("f1", "tcp", "joint5", "2", "0.1"),
                                mimic("f2", "tcp", "f1_joint", "-0.5", "0.01"))
    assert rep.ok, [f.title for f in rep.errors]
    f, = found
    assert f.code == "PLEM217" and "f2_joint" in f.title
    assert "-1 x joint5 + -0.04" in f.why, f.why
    model = rep.description.model
    assert model.mimic_source("f2_joint") == ("joint5", -1.0, pytest.approx(-0.04))
    assert model.mimic_source("f1_joint") == ("joint5", 2.0, 0.1)
    assert model.mimic_source("joint5") is None
