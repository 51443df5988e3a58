"""Collision meshes: capsules fitted to their vertices, found through the package path, cached
per model in the launch folder; the planner checks them (it warned "no collision geometry")."""

import json
import logging
import os
import shutil
import subprocess
import sys
from pathlib import Path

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


ROOT = Path(__file__).resolve().parents[1]


def _runtime_imports() -> set[str]:
    """The top-level modules that the runtime's code imports (lazily too)."""
    import ast

    found = set()
    for part in ("plem_runtime", "nodes", "bringup"):
        for path in (ROOT / part).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
                if isinstance(node, ast.Import):
                    found.update(a.name.split(".")[0] for a in node.names)
                elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                    found.add(node.module.split(".")[0])
    return found


@pytest.mark.parametrize("library", ["trimesh", "yourdfpy"])
def test_a_mesh_library_is_a_runtime_dependency_exactly_when_the_runtime_imports_it(library):
    """The capsule fit parses meshes with trimesh itself (from bytes read under
    mesh_files' caps): trimesh is declared, not left to come in through yourdfpy, which no
    runtime code imports and so is no runtime dependency (the tests compare with it)."""
    import re
    import tomllib

    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    declared = {re.split(r"[\s<>=!~;\[]", d, maxsplit=1)[0].lower()
                for d in project["dependencies"]}
    assert (library in declared) == (library in _runtime_imports()), sorted(declared)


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


# --- issue 28, item 2: a collision cache another user planted, or one that does not fit ------
NOBODY = 65534  # another user's uid (the tests run as root, who may give a file away)


def _colliding_states(planner, reference, count=18, seed=28):
    """``count`` joint states in collision for the robot with cylinders (a budget of
    samples, not of time); every one must collide for the mesh planner too."""
    rng = np.random.default_rng(seed)
    lim = planner.limits
    found = []
    for _ in range(20000):
        q = {n: float(rng.uniform(lim[n].min_position, lim[n].max_position)) for n in lim}
        if reference.collision.in_collision(q):
            found.append(q)
            if len(found) == count:
                return found
    raise AssertionError(f"only {len(found)} colliding states in 20000 samples")


@pytest.fixture
def fitted(mesh_robot, make_pkg, tmp_path):
    """The mesh robot, its colliding states, and the cache a first launch wrote (its name
    and document), with that first launch folder gone."""
    d, links = mesh_robot
    cylinders, _ = load(str(make_pkg(name="ref")))
    reference = Planner(cylinders.model, cylinders.srdf, joints_from(cylinders),
                        cylinders.kinematics)
    first = tmp_path / "launches" / "wim_launch_0"
    first.mkdir(parents=True)
    planner, _ = _planner(d, first)
    states = _colliding_states(planner, reference)
    assert all(planner.collision.in_collision(q) for q in states)
    cache = next(first.glob("collision_*.json"))
    name, doc = cache.name, json.loads(cache.read_text())
    shutil.rmtree(first)
    return d, states, name, doc


def _zeroed(doc):
    """The attack of issue 28: every capsule at radius 0."""
    doc = json.loads(json.dumps(doc))
    for c in doc["capsules"]:
        c["radius"] = 0.0
    return doc


def _plant(folder: Path, name: str, doc, *, owner=None, mode=0o644, folder_owner=None,
           folder_mode=None) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / name
    path.write_text(json.dumps(doc))
    os.chmod(path, mode)
    if owner is not None:
        os.chown(path, owner, owner)
    if folder_mode is not None:
        os.chmod(folder, folder_mode)
    if folder_owner is not None:
        os.chown(folder, folder_owner, folder_owner)
    future = 4e9  # newer than any cache of ours
    os.utime(path, (future, future))
    os.utime(folder, (future, future))
    return path


def _plant_variant(variant: str, launches: Path, launch_dir: Path, name: str, doc) -> Path:
    planted = _zeroed(doc)
    if variant == "file of another user in this launch folder":
        return _plant(launch_dir, name, planted, owner=NOBODY)
    if variant == "file others may write in this launch folder":
        return _plant(launch_dir, name, planted, mode=0o666)
    if variant == "folder of another user in the launch root":
        return _plant(launches / "wim_launch_9", name, planted, owner=NOBODY,
                      folder_owner=NOBODY, folder_mode=0o755)
    if variant == "folder others may write in the launch root":
        return _plant(launches / "wim_launch_9", name, planted, folder_mode=0o777)
    if variant == "link to another user's file":
        target = _plant(launches / "elsewhere", name, planted, owner=NOBODY,
                        folder_owner=NOBODY, folder_mode=0o755)
        (launch_dir / name).symlink_to(target)
        return launch_dir / name
    if variant == "link to a file of this user":
        target = _plant(launches / "wim_launch_8", "target.json", planted)
        (launches / "wim_launch_9").mkdir(mode=0o700)
        (launches / "wim_launch_9" / name).symlink_to(target)
        return launches / "wim_launch_9" / name
    raise AssertionError(variant)


PLANTED = ["file of another user in this launch folder",
           "file others may write in this launch folder",
           "folder of another user in the launch root",
           "folder others may write in the launch root",
           "link to another user's file", "link to a file of this user"]


@pytest.mark.parametrize("variant", PLANTED)
def test_a_cache_another_user_could_have_written_is_never_used(fitted, tmp_path, variant,
                                                               caplog):
    d, states, name, doc = fitted
    launches = tmp_path / "launches"
    launch_dir = launches / "wim_launch_1"
    launch_dir.mkdir(mode=0o700)
    planted = _plant_variant(variant, launches, launch_dir, name, doc)
    with caplog.at_level(logging.WARNING, logger="plem.planner"):
        planner, source = _planner(d, launch_dir)
    # refitted from the meshes: self-collision checking is on, every colliding goal refused
    assert source == "meshes"
    assert sum(1 for q in states if planner.collision.in_collision(q)) == len(states)
    assert all(c.radius > 0 for caps in planner.collision.caps.values() for c in caps)
    refused = [r.getMessage() for r in caplog.records if str(planted) in r.getMessage()]
    assert len(refused) == 1 and "not used" in refused[0], caplog.text  # named once


CORRUPT = {
    "radius 0": lambda doc: _zeroed(doc),
    "negative radius": lambda doc: {**doc, "capsules": [{**c, "radius": -c["radius"]}
                                                        for c in doc["capsules"]]},
    "NaN radius": lambda doc: {**doc, "capsules": [{**c, "radius": float("nan")}
                                                   for c in doc["capsules"]]},
    "radius too small to enclose the mesh": lambda doc: {
        **doc, "capsules": [{**c, "radius": c["radius"] / 2} for c in doc["capsules"]]},
    "end point moved off the mesh": lambda doc: {
        **doc, "capsules": [{**c, "a": [x + 1.0 for x in c["a"]]} for c in doc["capsules"]]},
    "infinite end point": lambda doc: {
        **doc, "capsules": [{**c, "b": [float("inf"), 0, 0]} for c in doc["capsules"]]},
    "a link left out": lambda doc: {**doc, "capsules": doc["capsules"][1:]},
    "a link twice": lambda doc: {**doc, "capsules": doc["capsules"] + doc["capsules"][:1]},
    "an unknown link": lambda doc: {**doc, "capsules": doc["capsules"] + [
        {**doc["capsules"][0], "link": "elsewhere"}]},
}


@pytest.mark.parametrize("damage", sorted(CORRUPT))
def test_a_cache_of_this_user_that_does_not_fit_the_meshes_is_fitted_again(
        fitted, tmp_path, damage, caplog):
    d, states, name, doc = fitted
    launch_dir = tmp_path / "launches" / "wim_launch_1"
    launch_dir.mkdir(mode=0o700)
    (launch_dir / name).write_text(json.dumps(CORRUPT[damage](doc)))
    with caplog.at_level(logging.WARNING, logger="plem.planner"):
        planner, source = _planner(d, launch_dir)
    assert source == "meshes"
    assert all(planner.collision.in_collision(q) for q in states)
    assert len([r for r in caplog.records if "not used" in r.getMessage()]) == 1, caplog.text
    # and written again, whole: the next start reads it
    again, source = _planner(d, launch_dir)
    assert source == "cache" and all(again.collision.in_collision(q) for q in states)


def test_a_cache_is_not_reused_for_other_mesh_bytes(mesh_robot, tmp_path):
    """The key covers each mesh's bytes: a mesh rewritten (same URDF) is fitted again."""
    from meshes import write_stl

    d, links = mesh_robot
    _, source = _planner(d, tmp_path)
    assert source == "meshes" and _planner(d, tmp_path)[1] == "cache"
    write_stl(d.package.path / "meshes" / "collision" / f"{links[0]}.stl",
              cylinder_triangles(0.2, 0.5), 0.001)
    planner, source = _planner(d, tmp_path)
    assert source == "meshes"
    radius = max(c.radius for c in planner.collision.caps[links[0]])
    assert radius == pytest.approx(0.2, abs=1e-3)


def test_a_planted_collision_cache_never_switches_self_collision_off(make_pkg, tmp_path,
                                                                    request):
    """Issue 28, item 2, on real processes: a zero-radius cache another user planted in the
    launch root (and one given to another user in our own launch folder) switched
    self-collision checking off: 18 of 18 colliding goals had been refused, and none were."""
    from conftest import Launch, robot_name as unique_name
    from plem_runtime.client import RobotClient

    robot_name = unique_name(request)
    pkg = make_pkg()
    mesh_collisions(pkg)
    env = {"PLEM_PACKAGE_PATH": str(pkg.parent)}
    d, _ = load(str(pkg))
    cylinders, _ = load(str(make_pkg(name="ref")))
    offline = _planner(d, None)[0]
    reference = Planner(cylinders.model, cylinders.srdf, joints_from(cylinders),
                        cylinders.kinematics)
    goals = _colliding_states(offline, reference)
    start = {n: 0.0 for n in offline.limits}
    assert offline.collision.in_collision(start) is None
    args = (f"description_package:={pkg}", f"robot_name:={robot_name}", "bridge:=false",
            "ai_server:=false")

    def refused(launch) -> int:
        with RobotClient(robot_name, connect=[launch.endpoint]) as client:
            codes = [client.plan(joint_positions=q, start_state=start).error_code
                     for q in goals]
        return codes.count("GOAL_IN_COLLISION")

    with Launch(tmp_path, *args, env=env) as first:
        first.wait_line("planner ready", timeout=90)
        assert refused(first) == len(goals)
    assert first.proc.returncode == 0, first.text
    ours = next(first.root.glob("wim_launch_*/collision_*.json"))
    doc = json.loads(ours.read_text())
    _plant(first.root / "wim_launch_99999999_999999", ours.name, _zeroed(doc), owner=NOBODY,
           folder_owner=NOBODY, folder_mode=0o755)
    ours.unlink()
    _plant(ours.parent, ours.name, _zeroed(doc), owner=NOBODY)
    with Launch(tmp_path, *args, env=env, port=first.port) as second:
        second.wait_line("planner ready", timeout=90)
        assert refused(second) == len(goals), second.text
        assert "capsule(s) from meshes" in second.text, second.text
        assert second.text.count("not used") == 2, second.text
    assert second.proc.returncode == 0, second.text


# --- issue 28, item 7: a collision mesh that is a device, a FIFO or too large ----------------
HOSTILE_MESHES = ["a link to /dev/zero", "a FIFO", "larger than 64 MiB"]


def _make_hostile(kind: str, path: Path) -> None:
    path.unlink()
    if kind == "a link to /dev/zero":
        path.symlink_to("/dev/zero")
    elif kind == "a FIFO":
        os.mkfifo(path)
    else:  # sparse: no disk is used
        with open(path, "wb") as f:
            f.truncate(64 * 2 ** 20 + 1)


@pytest.mark.parametrize("kind", HOSTILE_MESHES)
def test_a_collision_mesh_that_is_not_a_regular_file_is_a_validation_error(make_pkg, tmp_path,
                                                                            kind):
    from conftest import clean_env, run_plem
    from test_launch import run_plem_launch

    pkg = make_pkg()
    links = mesh_collisions(pkg)
    _make_hostile(kind, pkg / "meshes" / "collision" / f"{links[0]}.stl")
    env = clean_env(PLEM_PACKAGE_PATH=str(pkg.parent))
    proc = run_plem("validate-description", str(pkg), "--json", env=env, timeout=60)
    assert proc.returncode == 1 and "Traceback" not in proc.stdout + proc.stderr, proc.stderr
    found = [f for f in json.loads(proc.stdout)["findings"] if f["code"] == "PLEM220"]
    assert len(found) == 1, proc.stdout
    assert f"meshes/collision/{links[0]}.stl" in found[0]["title"]
    assert f"'{links[0]}'" in found[0]["title"] and found[0]["file"].startswith("urdf/")
    # and plem-launch stops with it, before any component starts
    launch = run_plem_launch(f"description_package:={pkg}", "bridge:=false",
                             "ai_server:=false", env={**env, "PLEM_LAUNCH_ROOT":
                                                      str(tmp_path / "launches")})
    out = launch.stdout + launch.stderr
    assert launch.returncode != 0 and "Traceback" not in out, out
    assert f"{links[0]}.stl" in out and "WHAT:" in out and "HOW:" in out, out


@pytest.mark.parametrize("kind", HOSTILE_MESHES)
def test_the_planner_never_reads_a_mesh_that_is_not_a_regular_file(make_pkg, tmp_path, kind):
    """A mesh swapped after the launch was validated: the planner starts, warns about that
    link, and checks the others. Run apart, with its memory capped (the old code read
    /dev/zero until MemoryError, and hung on a FIFO)."""
    pkg = make_pkg()
    links = mesh_collisions(pkg)
    _make_hostile(kind, pkg / "meshes" / "collision" / f"{links[0]}.stl")
    launch_dir = tmp_path / "launches" / "wim_launch_1"
    launch_dir.mkdir(parents=True, mode=0o700)
    code = (
        "import json, resource, sys\n"
        "resource.setrlimit(resource.RLIMIT_AS, (4 << 30, 4 << 30))\n"
        "from pathlib import Path\n"
        "from plem_runtime.description.loader import validate\n"
        "from plem_runtime.description.package_path import PackagePath\n"
        "from plem_runtime.launch.description_to_plan import joints_from\n"
        "from plem_runtime.motion.mesh_capsules import mesh_capsules\n"
        "from plem_runtime.motion.planning import Planner\n"
        "d = validate(sys.argv[1]).description\n"
        "meshes, problems, source = mesh_capsules(d.model, d.urdf_xml, PackagePath(),\n"
        "                                         Path(sys.argv[2]))\n"
        "p = Planner(d.model, d.srdf, joints_from(d), d.kinematics, meshes, problems)\n"
        "print(json.dumps({'problems': problems, 'checked': sorted(p.collision.caps),\n"
        "                  'warnings': p.warnings}))\n")
    proc = subprocess.run([sys.executable, "-c", code, str(pkg), str(launch_dir)],
                          capture_output=True, text=True, timeout=120,
                          env={**os.environ, "PLEM_PACKAGE_PATH": str(pkg.parent)})
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout.splitlines()[-1])
    assert set(out["problems"]) == {links[0]}
    assert "not a regular file" in out["problems"][links[0]] or \
        "more than the 64 MiB" in out["problems"][links[0]]
    assert set(links[1:]) <= set(out["checked"]) and links[0] not in out["checked"]
    warning = next(w for w in out["warnings"] if "no collision geometry" in w)
    assert links[0] in warning


def test_a_planner_started_on_a_fifo_mesh_serves_and_names_it(make_pkg, tmp_path, request):
    """A real planner process, started from a launch's plan after a mesh became a FIFO (the
    old planner hung in it at start, and never served): it comes up, names the link in its
    warning, and refuses the colliding goals of the other links."""
    from conftest import Launch, Node, clean_env, robot_name as unique_name
    from plem_runtime.client import RobotClient

    robot = unique_name(request)
    pkg = make_pkg()
    links = mesh_collisions(pkg)
    env = {"PLEM_PACKAGE_PATH": str(pkg.parent)}
    d, _ = load(str(pkg))
    cylinders, _ = load(str(make_pkg(name="ref")))
    offline = _planner(d, None)[0]
    reference = Planner(cylinders.model, cylinders.srdf, joints_from(cylinders),
                        cylinders.kinematics)
    # colliding goals that do not need the link whose mesh goes
    goals = [q for q in _colliding_states(offline, reference, count=60)
             if links[0] not in reference.collision.in_collision(q)][:5]
    assert len(goals) == 5
    start = {n: 0.0 for n in offline.limits}
    with Launch(tmp_path, f"description_package:={pkg}", f"robot_name:={robot}",
                "planner:=false", "bridge:=false", "ai_server:=false", env=env) as launch:
        launch.ready(timeout=90)
        mesh = pkg / "meshes" / "collision" / f"{links[0]}.stl"
        mesh.unlink()
        os.mkfifo(mesh)
        with Node("planner", "--plan", str(launch.launch_dir() / "plan.json"),
                  env=clean_env(**env)) as planner:
            planner.wait_line("planner ready", timeout=60)
            warning = planner.wait_line("no collision geometry")
            assert links[0] in warning and "not a regular file" in warning, planner.text
            with RobotClient(robot, connect=[launch.endpoint]) as client:
                codes = [client.plan(joint_positions=q, start_state=start).error_code
                         for q in goals]
            assert codes == ["GOAL_IN_COLLISION"] * len(goals), (codes, planner.text)
            assert planner.proc.poll() is None and "Traceback" not in planner.text
        assert planner.proc.returncode == 0, planner.text
    assert launch.proc.returncode == 0, launch.text


def test_a_cache_fitted_to_the_even_sample_alone_is_never_used(mesh_robot, tmp_path):
    """review23: a cached capsule was checked against SAMPLE vertices spread evenly over
    the mesh file, a sample anyone who reads the mesh knows. A vendor mesh has more than
    SAMPLE / 3 triangles, so a capsule fitted to the sampled triangles alone passed while a
    protrusion on the others (here 0.25 m out from a 4 cm link) lay outside it: the
    self-collision check of that link shrank to the even sample's hull."""
    from meshes import cylinder_triangles, write_stl

    d, links = mesh_robot
    link = links[0]
    body = cylinder_triangles(0.04, 0.3, sides=2000)  # 8000 triangles
    count = len(body) + 900
    sampled = set(np.linspace(0, count - 1, mc.SAMPLE // 3).astype(int).tolist())
    free = [i for i in range(count) if i not in sampled]
    rng = np.random.default_rng(23)
    spike_at = set(rng.choice(free, 900, replace=False).tolist())
    spike = [((0.25, 0.0, 0.0), (0.24, 0.01, 0.0), (0.24, -0.01, 0.01))] * 900
    tris, it_body, it_spike = [], iter(body), iter(spike)
    for i in range(count):
        tris.append(next(it_spike) if i in spike_at else next(it_body))
    path = Path(d.package.path) / "meshes" / "collision" / f"{link}.stl"
    write_stl(path, tris, 0.001)
    launch_dir = tmp_path / "launches" / "wim_launch_1"
    launch_dir.mkdir(parents=True, mode=0o700)
    planner, source = _planner(d, launch_dir)
    assert source == "meshes"
    tip = np.array([0.25, 0.0, 0.0])
    fresh = planner.collision.caps[link]
    cache = next(launch_dir.glob("collision_*.json"))
    doc = json.loads(cache.read_text())
    # a capsule fitted to the even sample only: it misses the spike
    even = mc._sample(path.read_bytes(), "stl") * 0.001
    thin = mc.fit_capsule(even)
    assert not mc._encloses(thin, np.array([[0.25, 0.0, 0.0]])) and thin.radius < 0.06
    for c in doc["capsules"]:
        if c["link"] == link:
            c["a"], c["b"], c["radius"] = list(thin.a), list(thin.b), thin.radius
    cache.write_text(json.dumps(doc))
    for _ in range(3):  # never, whatever the start's draw
        caps, _, source = mc.mesh_capsules(d.model, d.urdf_xml, PackagePath(), launch_dir)
        assert source == "meshes", "a capsule that misses the mesh was used"
        assert mc._encloses(caps[(link, 0)], tip[None, :]), caps[(link, 0)]
        cache.write_text(json.dumps(doc))
    assert fresh


def test_a_cache_that_misses_one_spike_of_a_large_binary_mesh_is_never_used(mesh_robot,
                                                                            tmp_path):
    """review23: a random draw of SAMPLE vertices finds one triangle of 30,000 at about one
    start in twenty: a capsule that leaves out a single thin spike (a bracket 0.2 m out
    from a 4 cm link) passed nineteen times in twenty. A binary STL is checked whole (its
    vertices are read as an array, in bounded chunks)."""
    from meshes import cylinder_triangles, write_stl

    d, links = mesh_robot
    link = links[0]
    body = cylinder_triangles(0.04, 0.3, sides=7500)  # 30,000 triangles
    sampled = set(np.linspace(0, len(body), mc.SAMPLE // 3).astype(int).tolist())
    at = next(i for i in range(len(body) // 2, len(body)) if i not in sampled)
    spike = ((0.24, 0.0, 0.0), (0.03, 0.002, 0.0), (0.03, -0.002, 0.0))
    tris = body[:at] + [spike] + body[at:]
    path = Path(d.package.path) / "meshes" / "collision" / f"{link}.stl"
    write_stl(path, tris, 0.001)
    launch_dir = tmp_path / "launches" / "wim_launch_1"
    launch_dir.mkdir(parents=True, mode=0o700)
    mc.mesh_capsules(d.model, d.urdf_xml, PackagePath(), launch_dir)
    cache = next(launch_dir.glob("collision_*.json"))
    doc = json.loads(cache.read_text())
    pts = np.array([v for tri in body for v in tri])  # every vertex but the spike's
    thin = mc.fit_capsule(pts)
    assert not mc._encloses(thin, np.array([spike[0]]))
    for c in doc["capsules"]:
        if c["link"] == link:
            c["a"], c["b"], c["radius"] = list(thin.a), list(thin.b), thin.radius
    for _ in range(5):
        cache.write_text(json.dumps(doc))
        caps, _, source = mc.mesh_capsules(d.model, d.urdf_xml, PackagePath(), launch_dir)
        assert source == "meshes", "a capsule that misses the spike was used"
        assert mc._encloses(caps[(link, 0)], np.array([spike[0]]))
    # and a cache this user wrote of the same mesh is used
    assert mc.mesh_capsules(d.model, d.urdf_xml, PackagePath(), launch_dir)[2] == "cache"
