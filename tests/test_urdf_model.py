"""The URDF model's graph and its mimic joints (issue 28, items 5 and 8): a kinematic loop is
a finding, never a hang, and every walk of the tree is bounded; mimic joints are checked."""

import resource
import subprocess
import sys
import textwrap

import pytest

from conftest import clean_env, run_plem
from plem_runtime.description.loader import inspect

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
    rep = inspect(str(pkg))
    assert rep.description is None and not rep.ok
    f, = [f for f in rep.findings if f.code == "PLEM204"]
    assert "'joint2' and 'loop'" in f.why and f.file == URDF
