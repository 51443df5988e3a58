"""Collision meshes: capsules fitted to their vertices, found through the package path, cached
per model in the launch folder; the planner checks them (it warned "no collision geometry")."""

import numpy as np
import pytest

from meshes import cylinder_triangles, mesh_collisions
from plem_runtime.description.loader import load
from plem_runtime.description.package_path import PackagePath
from plem_runtime.launch.description_to_plan import joints_from
from plem_runtime.motion import mesh_capsules as mc
from plem_runtime.motion.planning import Planner


def _contains(cap, points, slack=1e-9):
    a, b = np.array(cap.a), np.array(cap.b)
    ab = b - a
    for p in points:
        t = 0.0 if not ab.any() else float(np.clip((p - a) @ ab / (ab @ ab), 0.0, 1.0))
        assert np.linalg.norm(p - (a + t * ab)) <= cap.radius + slack


@pytest.mark.parametrize("seed", range(5))
def test_fitted_capsule_contains_every_vertex(seed):
    rng = np.random.default_rng(seed)
    pts = rng.normal(size=(300, 3)) * rng.uniform(0.01, 0.3, size=3)
    pts = pts @ np.linalg.qr(rng.normal(size=(3, 3)))[0] + rng.normal(size=3)
    _contains(mc.fit_capsule(pts), pts)


def test_a_cylinder_mesh_gets_about_its_own_capsule():
    pts = np.array([v for tri in cylinder_triangles(0.05, 0.3) for v in tri])
    cap = mc.fit_capsule(pts)
    _contains(cap, pts)
    assert cap.radius == pytest.approx(0.05, abs=1e-3)
    # the end caps cover the rims: the segment is shorter than the cylinder
    assert 0.2 < np.linalg.norm(np.subtract(cap.b, cap.a)) < 0.3


@pytest.fixture
def mesh_robot(make_pkg, monkeypatch, tmp_path):
    pkg = make_pkg()
    links = mesh_collisions(pkg)
    monkeypatch.setenv("PLEM_PACKAGE_PATH", str(pkg.parent))
    d, _ = load(str(pkg))
    return d, links


def _planner(d, launch_dir):
    meshes, problems, source = mc.mesh_capsules(d.model, d.urdf_xml, PackagePath(), launch_dir)
    return Planner(d.model, d.srdf, joints_from(d), d.kinematics, meshes, problems), source


def test_the_planner_checks_mesh_links_and_caches_them(mesh_robot, make_pkg, tmp_path,
                                                       monkeypatch):
    d, links = mesh_robot
    cylinders, _ = load(str(make_pkg(name="ref")))  # the same robot with its cylinders
    assert len(links) >= 6
    first_dir = tmp_path / "launches" / "wim_launch_1"
    first_dir.mkdir(parents=True)
    planner, source = _planner(d, first_dir)
    assert source == "meshes"
    assert not any("no collision geometry" in w for w in planner.warnings), planner.warnings
    assert set(links) <= set(planner.collision.caps)
    assert list(first_dir.glob("collision_*.json"))
    # the same robot with its cylinders: every collision it finds, the mesh capsules find
    reference = Planner(cylinders.model, cylinders.srdf, joints_from(cylinders),
                        cylinders.kinematics)
    rng = np.random.default_rng(3)
    lim = planner.limits
    hits = 0
    for _ in range(20000):  # a budget of samples, not of time
        q = {n: float(rng.uniform(lim[n].min_position, lim[n].max_position)) for n in lim}
        if reference.collision.in_collision(q):
            hits += 1
            assert planner.collision.in_collision(q), q
            if hits == 10:
                break
    assert hits == 10
    # a relaunch (a new launch folder next to the first) reads the cache: no mesh is loaded

    def no_loading(*a, **k):
        raise AssertionError("a cached mesh was loaded again")

    monkeypatch.setattr(mc, "_load_vertices", no_loading)
    second_dir = tmp_path / "launches" / "wim_launch_2"
    second_dir.mkdir()
    again, source = _planner(d, second_dir)
    assert source == "previous launch" and list(second_dir.glob("collision_*.json"))
    assert again.collision.caps.keys() == planner.collision.caps.keys()
    assert _planner(d, second_dir)[1] == "cache"


def test_a_damaged_cache_is_fitted_again(mesh_robot, tmp_path):
    d, links = mesh_robot
    _, source = _planner(d, tmp_path)
    cache = next(tmp_path.glob("collision_*.json"))
    cache.write_text('{"version": 1, "capsules": [{"link": 3}]}')  # damaged, valid JSON
    planner, source = _planner(d, tmp_path)
    assert source == "meshes" and set(links) <= set(planner.collision.caps)
    assert _planner(d, tmp_path)[1] == "cache"  # and written again, whole


def test_a_mesh_that_cannot_be_found_is_named(mesh_robot, tmp_path):
    d, links = mesh_robot
    (d.package.path / "meshes" / "collision" / f"{links[0]}.stl").unlink()
    planner, _ = _planner(d, tmp_path)
    warning = next(w for w in planner.warnings if "no collision geometry" in w)
    assert f"{links[0]} (mesh package://" in warning and "not found" in warning


def test_validate_description_does_not_import_trimesh(mesh_robot):
    import os
    import subprocess
    import sys

    d, _ = mesh_robot
    code = ("import sys; from plem_runtime.cli.main import main\n"
            "try:\n    code = main(['validate-description', sys.argv[1]])\n"
            "except SystemExit as e:\n    code = e.code\n"
            "print('EXIT', code, 'TRIMESH' if 'trimesh' in sys.modules else 'CLEAN')")
    out = subprocess.run([sys.executable, "-c", code, str(d.package.path)],
                         capture_output=True, text=True, timeout=60,
                         env={**os.environ, "PLEM_PACKAGE_PATH": str(d.package.path.parent)})
    # the package with mesh collisions validated (exit 0) and trimesh was never imported
    assert out.stdout.strip().endswith("EXIT 0 CLEAN"), out.stdout + out.stderr


def test_a_relaunch_reads_the_collision_cache_on_real_processes(make_pkg, tmp_path):
    from conftest import Launch

    pkg = make_pkg()
    mesh_collisions(pkg)
    env = {"PLEM_PACKAGE_PATH": str(pkg.parent)}
    args = (f"description_package:={pkg}", "bridge:=false", "ai_server:=false")
    with Launch(tmp_path, *args, env=env) as first:
        first.wait_line("planner ready", timeout=60)
        assert "capsule(s) from meshes" in first.text, first.text
        assert "no collision geometry" not in first.text
    assert first.proc.returncode == 0, first.text
    with Launch(tmp_path, *args, env=env, port=first.port) as second:
        second.wait_line("planner ready", timeout=60)
        assert "capsule(s) from previous launch" in second.text, second.text
    assert second.proc.returncode == 0, second.text
    assert len(list(first.root.glob("wim_launch_*/collision_*.json"))) == 2
