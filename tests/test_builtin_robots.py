"""The built-in packages: rendered from plem_runtime.description.builtin_robots, shipped in configs/,
clean under validation, and read the same way by yourdfpy as by our own parser."""

import math

import pytest

from plem_runtime.description.builtin_robots import ROBOT_TYPES, builtin_specs
from plem_runtime.description.loader import load
from plem_runtime.description.package_path import builtin_root
from plem_runtime.description.scaffold import render


@pytest.mark.parametrize("package", sorted(builtin_specs()))
def test_committed_files_match_the_specs(package):
    root = builtin_root() / package
    rendered = render(builtin_specs()[package])
    on_disk = {str(p.relative_to(root)) for p in root.rglob("*") if p.is_file()}
    assert on_disk == set(rendered), "run: python -m plem_runtime.description.builtin_robots configs"
    for rel, text in rendered.items():
        assert (root / rel).read_text() == text, rel


@pytest.mark.parametrize("robot_type", ROBOT_TYPES)
def test_robot_type_packages_follow_the_protocol(robot_type):
    d, warnings = load(f"{robot_type}_description")
    assert warnings == []
    dof = 7 if "rp2" in robot_type else 6
    assert d.model.actuated == tuple(f"joint{i}" for i in range(dof))
    assert set(d.model.links) >= {f"link{i}" for i in range(dof + 1)} | {"tcp"}
    assert d.srdf.group("arm").chains == (("link0", "tcp"),)
    assert {s.name for s in d.srdf.group_states} == {"home", "zero"}
    home = d.srdf.state("arm", "home").values
    expected = [0, 0, -1.57, 0, -1.57, 0] if dof == 6 else [0, 0, 0, -1.57, 0, -1.57, 0]
    assert [home[f"joint{i}"] for i in range(dof)] == expected
    assert d.files.compat_version == "1.0.0"
    lim = d.limits
    wide = robot_type in ("indy7_v2", "indy12_v2")
    assert math.isclose(lim["joint5"].max_position, math.radians(215 if wide else 175),
                        rel_tol=1e-6)
    assert math.isclose(lim["joint0"].max_position, math.radians(175), rel_tol=1e-6)
    assert lim["joint2"].max_effort == 197.23 and lim["joint3"].max_effort == 79.79


def test_velocity_limits_are_the_vendor_figures():
    deg = {t: [round(math.degrees(load(f"{t}_description")[0].limits[f"joint{i}"].max_velocity))
               for i in range(7 if "rp2" in t else 6)] for t in ROBOT_TYPES}
    assert deg["indy7_v2"] == [150, 150, 150, 180, 180, 180]
    assert deg["indy12_v2"] == [120, 120, 120, 150, 150, 150]
    assert deg["indyrp2"] == deg["indyrp2_v2"] == [150, 150, 150, 150, 180, 180, 180]


def test_default_package_is_the_indy7_v2():
    wim, _ = load("wim_description")
    indy, _ = load("indy7_v2_description")
    assert wim.robot_name == "wim"
    assert [wim.model.joints[j].xyz for j in wim.model.actuated] == \
        [indy.model.joints[j].xyz for j in indy.model.actuated]


def test_yourdfpy_reads_the_same_model():
    yourdfpy = pytest.importorskip("yourdfpy")
    import io
    for package in sorted(builtin_specs()):
        d, _ = load(package)
        urdf = yourdfpy.URDF.load(io.StringIO(d.urdf_xml), load_meshes=False,
                                  build_scene_graph=False)
        assert urdf.actuated_joint_names == list(d.model.actuated)
        for name in d.model.actuated:
            ours, theirs = d.model.joints[name], urdf.joint_map[name]
            assert theirs.limit.lower == pytest.approx(ours.lower)
            assert theirs.limit.velocity == pytest.approx(ours.velocity)
            assert list(theirs.origin[:3, 3]) == pytest.approx(list(ours.xyz))
