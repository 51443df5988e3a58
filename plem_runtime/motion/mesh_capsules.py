"""Capsules fitted to collision meshes, with a cache per model in the launch folder.

Most vendor URDFs give collision geometry as meshes (``package://<pkg>/meshes/.../*.stl``).
The planner checks capsules, so each mesh becomes the capsule that contains every vertex:
its axis is the vertices' principal direction through their centroid, its radius the
largest distance of a vertex from that axis, and its end points as far inwards as the
hemispherical caps still cover the vertices beyond them. A capsule is a conservative hull:
it never misses a contact of the mesh, and may report one a few millimetres early.

Meshes are found through the package path (``package://``) or as absolute ``file://`` /
plain paths; a relative path has no base once the URDF is expanded, so it is named as not
found. They are loaded with trimesh, imported only here and only when a mesh is
not already in the cache: ``plem validate-description`` and the other components never pay
for it. The cache (``collision_<hash>.json``, the hash of the URDF and of every mesh file's
bytes) is written atomically into the launch folder; a relaunch finds it in the previous
launch folders (``PLEM_LAUNCH_KEEP`` of them are kept) and copies it.
"""

from __future__ import annotations

import hashlib
import json
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from plem_runtime.atomicio import write_atomic
from plem_runtime.description.package_path import PackagePath, resolve_mesh
from plem_runtime.description.urdf_model import RobotModel

log = logging.getLogger("plem.planner")

CACHE_VERSION = 1


@dataclass(frozen=True)
class MeshCapsule:
    """A capsule in the mesh's own frame (before the collision origin), in metres."""

    a: tuple[float, float, float]
    b: tuple[float, float, float]
    radius: float


def fit_capsule(vertices: np.ndarray) -> MeshCapsule:
    """The capsule along the principal axis that contains every vertex (n x 3)."""
    v = np.asarray(vertices, dtype=float)
    centre = v.mean(axis=0)
    d = v - centre
    if len(v) < 2 or not np.any(d):
        c = tuple(float(x) for x in centre)
        return MeshCapsule(c, c, 0.0)
    _, _, vt = np.linalg.svd(d, full_matrices=False)
    axis = vt[0]
    t = d @ axis
    radial = np.linalg.norm(d - np.outer(t, axis), axis=1)
    radius = float(radial.max())
    reach = np.sqrt(np.maximum(radius * radius - radial * radial, 0.0))
    lo = float((t + reach).min())  # the segment may start no later than this
    hi = float((t - reach).max())
    if lo > hi:  # short and wide: a sphere-like capsule about the middle
        mid = (lo + hi) / 2
        lo = hi = mid
        radius = float(np.sqrt(((t - mid) ** 2 + radial ** 2).max()))
    a, b = centre + lo * axis, centre + hi * axis
    return MeshCapsule(tuple(float(x) for x in a), tuple(float(x) for x in b),
                       radius * (1 + 1e-9) + 1e-9)


def _load_vertices(path: Path, scale) -> np.ndarray:
    import trimesh  # only here: it pulls in a lot, and only the planner needs it

    mesh = trimesh.load(str(path), force="mesh")
    vertices = np.asarray(mesh.vertices, dtype=float)
    if not len(vertices):
        raise ValueError("the mesh has no vertices")
    if scale is not None:
        vertices = vertices * np.asarray(scale, dtype=float)
    return vertices


def _cache_key(urdf_xml: str, files: list[Path]) -> str:
    h = hashlib.sha256(f"{CACHE_VERSION}\n".encode())
    h.update(urdf_xml.encode())
    for path in files:
        try:
            h.update(path.read_bytes())
        except OSError:
            h.update(b"missing:" + str(path).encode())
    return h.hexdigest()[:20]


def _previous(launch_dir: Path, name: str) -> Path | None:
    """The newest copy of cache ``name`` in the launch folders next to ``launch_dir``."""
    try:
        siblings = sorted((p for p in launch_dir.parent.glob(f"*/{name}")
                           if p.parent != launch_dir), key=lambda p: p.stat().st_mtime,
                          reverse=True)
    except OSError:
        return None
    return siblings[0] if siblings else None


def mesh_capsules(model: RobotModel, urdf_xml: str, package_path: PackagePath,
                  launch_dir: Path | None) -> tuple[dict[tuple[str, int], MeshCapsule],
                                                    dict[str, str], str]:
    """Capsules for every mesh collision geometry of ``model``: ({(link, index of the
    <collision>): capsule}, {link: why a mesh could not be used}, where they came from:
    "none", "cache", "previous launch" or "meshes")."""
    wanted = [(name, i, g) for name, link in model.links.items()
              for i, g in enumerate(link.collisions) if g.kind == "mesh" and g.mesh]
    if not wanted:
        return {}, {}, "none"
    paths = {(name, i): resolve_mesh(g.mesh, package_path) for name, i, g in wanted}
    key = _cache_key(urdf_xml, sorted({p for p in paths.values() if p is not None}))
    cache_name = f"collision_{key}.json"
    source = "meshes"
    cached = None
    if launch_dir is not None:
        for candidate, label in ((launch_dir / cache_name, "cache"),
                                 (_previous(launch_dir, cache_name), "previous launch")):
            if candidate is None or not candidate.is_file():
                continue
            try:
                cached = json.loads(candidate.read_text())
                source = label
                break
            except (OSError, ValueError):
                cached = None
    try:
        if not isinstance(cached, dict) or cached.get("version") != CACHE_VERSION:
            raise ValueError("no cache of this version")
        caps = {(c["link"], int(c["index"])): MeshCapsule(tuple(c["a"]), tuple(c["b"]),
                                                          float(c["radius"]))
                for c in cached["capsules"]}
        problems = dict(cached.get("problems", {}))
    except (KeyError, TypeError, ValueError):
        source = "meshes"  # absent, older or damaged: fit again (and overwrite it)
    else:
        if source == "previous launch" and launch_dir is not None:
            try:
                write_atomic(launch_dir / cache_name, json.dumps(cached))
            except OSError as exc:
                log.warning("cannot copy the collision cache into %s: %s", launch_dir, exc)
        return caps, problems, source
    caps, problems = {}, {}
    for name, i, g in wanted:
        path = paths[(name, i)]
        if path is None or not path.is_file():
            problems[name] = f"mesh {g.mesh} not found through the package path"
            continue
        try:
            caps[(name, i)] = fit_capsule(_load_vertices(path, g.scale))
        except Exception as exc:  # trimesh raises many kinds for a file it cannot read
            problems[name] = f"mesh {g.mesh} could not be read ({type(exc).__name__}: {exc})"
    if launch_dir is not None:
        doc = {"version": CACHE_VERSION, "problems": problems,
               "capsules": [{"link": k[0], "index": k[1], "a": c.a, "b": c.b,
                             "radius": c.radius} for k, c in caps.items()]}
        try:
            write_atomic(launch_dir / cache_name, json.dumps(doc))
        except OSError as exc:
            log.warning("cannot write the collision cache in %s: %s", launch_dir, exc)
    return caps, problems, source
