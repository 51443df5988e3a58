"""Capsules fitted to collision meshes, with a cache per model in the launch folder.

Most vendor URDFs give collision geometry as meshes (``package://<pkg>/meshes/.../*.stl``).
The planner checks capsules, so each mesh becomes the capsule that contains every vertex:
its axis is the vertices' principal direction through their centroid, its radius the
largest distance of a vertex from that axis, and its end points as far inwards as the
hemispherical caps still cover the vertices beyond them. A capsule is a conservative hull:
it never misses a contact of the mesh, and may report one a few millimetres early.

Meshes are found through the package path (``package://``) or as absolute ``file://`` /
plain paths; a relative path has no base once the URDF is expanded, so it is named as not
found. Each mesh file is read once, as ``plem validate-description`` checks it
(:mod:`plem_runtime.description.mesh_files`: a regular file of at most 64 MiB; all of them at
most :data:`MESHES_MAX_BYTES`), and those bytes are hashed and fitted: a mesh that is not
read is named in the planner's "no collision geometry" warning, and its link is not checked.
They are parsed with trimesh (from the bytes, in one of :data:`FORMATS`), imported only
here and only when a mesh is not already in the cache: ``plem validate-description`` and
the other components never pay for it. Not through yourdfpy's mesh loading: its
``package://`` handlers drop the package's name (the file is looked for under one folder,
that folder's parents and the working directory, not through the package path), and it
hands trimesh a path, which trimesh opens and reads itself, without these caps.

The cache (``collision_<key>.json``; the key hashes the fit's version, the URDF and every
mesh's bytes) is written atomically (0600) into the launch folder; a relaunch finds it in
the previous launch folders (``PLEM_LAUNCH_KEEP`` of them are kept) and copies it. The launch
root is shared (``/tmp``), so a cache is read only when this user wrote it in a private
folder (:func:`plem_runtime.trusted_files.read_private`: this user's, not writable by
others, no symbolic link followed), and used only when it fits these meshes
(:func:`_check_cache`: the same key, one capsule for each mesh collision, finite end points,
a finite positive radius that encloses an evenly spread sample of :data:`SAMPLE` of the
mesh's vertices, and every vertex of a binary STL, or as many more drawn at random at each
start of an ASCII one: the even sample is known to whoever reads the mesh). Any other is named in the log once, never used, and the meshes are fitted
again. Only STL meshes (binary or ASCII) are cached, the formats whose vertices are sampled
without trimesh; others are fitted at every start.
"""

from __future__ import annotations

import hashlib
import io
import json
import logging
import math
import os
import re
import secrets
import stat
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from plem_runtime.atomicio import write_atomic
from plem_runtime.description.mesh_files import MESHES_MAX_BYTES, read_mesh
from plem_runtime.description.package_path import PackagePath, resolve_mesh
from plem_runtime.trusted_files import UntrustedFile, read_private, untrusted_folder
from plem_runtime.description.urdf_model import RobotModel

log = logging.getLogger("plem.planner")

CACHE_VERSION = 2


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
        return MeshCapsule(c, c, 1e-9)  # a point: positive, as every radius (a cache check)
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


#: the mesh formats read (from the bytes already read and hashed: trimesh is never given a
#: path, so no file beside the mesh is opened, and no archive format is unpacked)
FORMATS = {"stl", "obj", "dae", "ply", "off", "glb"}
#: bytes: the largest cache read (a capsule is about 200 bytes)
CACHE_MAX_BYTES = 4 * 1024 * 1024
#: vertices of each mesh a loaded cache's capsule must enclose (evenly spread over the file)
SAMPLE = 4096
#: m: no end point or radius of a cached capsule is further out (a link is not a kilometre)
MAX_METRES = 1000.0
#: caches of this name tried at most (PLEM_LAUNCH_KEEP launch folders are kept, 10 by default)
MAX_CANDIDATES = 32


@dataclass(frozen=True)
class _Mesh:
    """A mesh file as read: its bytes, their hash, and vertices to check a cached capsule
    against (None: the format is not sampled, and its capsule is never cached)."""

    data: bytes
    digest: str
    sample: np.ndarray | None  # unscaled


@dataclass(frozen=True)
class _Expected:
    """What a cached capsule of one (link, index) must fit: its mesh's hash, and that
    mesh's sampled vertices as this collision scales them."""

    digest: str
    sample: np.ndarray
    #: vertices drawn at random at this start (scaled as ``sample``): a cached capsule must
    #: enclose these too, so that it cannot be fitted to the even sample alone
    drawn: np.ndarray | None = None
    #: m: how far a vertex read here may lie from trimesh's (which merges vertices closer
    #: than 1e-8 in the file's units): a fresh fit's radius grows by this much
    slack: float = 0.0
    #: a binary STL's bytes and this collision's scale: its every vertex is checked (read
    #: as an array, a chunk at a time), since a random draw misses a thin spike of one
    #: triangle of thousands at most starts
    binary: bytes | None = None
    scale: np.ndarray | None = None


#: triangles of a binary STL checked at once (about 3.5 MB of vertices as floats)
CHECK_CHUNK = 1 << 16


def _binary_count(data: bytes) -> int | None:
    """The triangle count of a binary STL (80-byte header, count, 50-byte triangles)."""
    count = int.from_bytes(data[80:84], "little") if len(data) >= 84 else -1
    return count if count >= 0 and len(data) == 84 + 50 * count else None


def _encloses_binary(cap: MeshCapsule, data: bytes, scale: np.ndarray) -> bool:
    """Whether ``cap`` encloses every finite vertex of binary STL ``data``, scaled."""
    count = _binary_count(data) or 0
    triangles = np.frombuffer(data, _STL_TRIANGLE, count, 84)["v"]  # a view, no copy
    for start in range(0, count, CHECK_CHUNK):
        v = triangles[start:start + CHECK_CHUNK].reshape(-1, 3).astype(float)
        v = v[np.isfinite(v).all(axis=1)] * scale
        if len(v) and not _encloses(cap, v):
            return False
    return True


_NUMBER = rb"([-+]?(?:[0-9.]+(?:[eE][-+]?[0-9]+)?|nan|inf\w*))"
_ASCII_VERTEX = re.compile(rb"vertex\s+" + rb"\s+".join([_NUMBER] * 3), re.IGNORECASE)
_STL_TRIANGLE = np.dtype([("normal", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")])


def _sample(data: bytes, suffix: str, rng: np.random.Generator | None = None
            ) -> np.ndarray | None:
    """About SAMPLE vertices of an STL mesh (binary or ASCII), unscaled, read without
    trimesh, in time and memory bounded by SAMPLE (not by the file); None for another
    format, or when none could be read. Spread evenly over the file, or, with ``rng``, drawn
    at random: the even sample is known to anyone who reads the mesh, so a capsule fitted to
    it alone passed a check of it while it missed the rest of the mesh (a protrusion on the
    triangles between the sampled ones); a random draw at each start is not known."""
    if suffix != "stl":
        return None
    count = _binary_count(data)
    if count is not None:  # binary: an 80-byte header, a count, 50-byte triangles
        triangles = np.frombuffer(data, _STL_TRIANGLE, count, 84)["v"]  # a view, no copy
        if count > SAMPLE // 3:
            triangles = triangles[np.linspace(0, count - 1, SAMPLE // 3).astype(int)
                                  if rng is None else rng.integers(0, count, SAMPLE // 3)]
        v = triangles.reshape(-1, 3).astype(float)
    elif data.lstrip()[:5].lower() == b"solid":
        found = []
        offsets = (len(data) * i // SAMPLE for i in range(SAMPLE)) if rng is None else \
            (int(x) for x in rng.integers(0, len(data), SAMPLE))
        for offset in dict.fromkeys(offsets):
            at = data.find(b"vertex", offset)
            m = _ASCII_VERTEX.match(data, at) if at >= 0 else None
            if m:
                try:
                    found.append([float(x) for x in m.groups()])
                except ValueError:
                    continue
        v = np.array(found, dtype=float).reshape(-1, 3)
    else:
        return None
    v = v[np.isfinite(v).all(axis=1)]
    return v if len(v) else None


def _load_vertices(data: bytes, suffix: str, scale) -> np.ndarray:
    import trimesh  # only here: it pulls in a lot, and only the planner needs it

    mesh = trimesh.load(io.BytesIO(data), file_type=suffix, force="mesh")
    vertices = np.asarray(mesh.vertices, dtype=float)
    vertices = vertices[np.isfinite(vertices).all(axis=1)]
    if not len(vertices):
        raise ValueError("the mesh has no vertices")
    if scale is not None:
        vertices = vertices * np.asarray(scale, dtype=float)
    return vertices


def _read_meshes(wanted, paths) -> tuple[dict[Path, _Mesh], dict[str, str]]:
    """Each mesh file read once (regular, capped: mesh_files), and {link: why not}."""
    read: dict[Path, _Mesh | str] = {}
    problems: dict[str, str] = {}
    total = 0
    for name, i, g in wanted:
        path = paths[(name, i)]
        if path is None:
            problems[name] = f"mesh {g.mesh} not found through the package path"
            continue
        if path not in read:
            suffix = path.suffix.lower().lstrip(".")
            try:
                if suffix not in FORMATS:
                    raise OSError(f"{path.suffix or 'no suffix'} is not a mesh format read "
                                  f"here ({', '.join(sorted(FORMATS))})")
                data = read_mesh(path)
                total += len(data)
                if total > MESHES_MAX_BYTES:
                    raise OSError(f"the collision meshes add up to more than "
                                  f"{MESHES_MAX_BYTES // 2 ** 20} MiB")
                read[path] = _Mesh(data, hashlib.sha256(data).hexdigest(),
                                   _sample(data, suffix))
            except FileNotFoundError:
                read[path] = "not found through the package path"
            except OSError as exc:
                read[path] = f"cannot be used: {exc.strerror if exc.strerror else exc}"
        if isinstance(read[path], str):
            problems[name] = f"mesh {g.mesh} {read[path]}"
    meshes = {p: r for p, r in read.items() if isinstance(r, _Mesh)}
    return meshes, problems


def _cache_key(urdf_xml: str, entries: list[tuple[str, int, str, str]]) -> str:
    """The hash of what the capsules are fitted from: the fit (CACHE_VERSION), the URDF
    (origins, scales, the links) and each mesh's (link, index, URI, content hash)."""
    h = hashlib.sha256(f"plem collision cache {CACHE_VERSION}\n".encode())
    h.update(urdf_xml.encode())
    for entry in sorted(entries):
        h.update(json.dumps(entry).encode())
    return h.hexdigest()[:32]


def _vector(value) -> tuple[float, float, float]:
    if not isinstance(value, list) or len(value) != 3 or \
            not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in value):
        raise ValueError("an end point is not three numbers")
    v = tuple(float(x) for x in value)
    if not all(math.isfinite(x) and abs(x) <= MAX_METRES for x in v):
        raise ValueError(f"an end point is not finite, or more than {MAX_METRES:g} m away")
    return v


def _encloses(cap: MeshCapsule, points: np.ndarray) -> bool:
    a, b = np.array(cap.a), np.array(cap.b)
    ab = b - a
    with np.errstate(all="ignore"):  # a NaN distance is no enclosure
        denom = float(ab @ ab)
        t = np.zeros(len(points)) if denom == 0 else \
            np.clip((points - a) @ ab / denom, 0.0, 1.0)
        dist = np.linalg.norm(points - (a + t[:, None] * ab), axis=1)
        return bool((dist <= cap.radius * (1 + 1e-6) + 1e-9).all())


def _check_cache(doc, key: str, expected: dict[tuple[str, int], _Expected]
                 ) -> dict[tuple[str, int], MeshCapsule]:
    """The capsules of a cache document, once it is shown to fit these meshes: this key,
    one capsule for each (link, index) expected, finite end points, a finite positive
    radius that encloses the mesh's sampled vertices. ValueError says why not."""
    if not isinstance(doc, dict) or doc.get("version") != CACHE_VERSION:
        raise ValueError(f"it is not a cache of version {CACHE_VERSION}")
    if doc.get("key") != key:
        raise ValueError("it was fitted to other meshes or another URDF")
    entries = doc.get("capsules")
    if not isinstance(entries, list):
        raise ValueError("it has no list of capsules")
    caps: dict[tuple[str, int], MeshCapsule] = {}
    for c in entries:
        if not isinstance(c, dict) or not isinstance(c.get("link"), str) or \
                type(c.get("index")) is not int:
            raise ValueError("a capsule names no link and index")
        k = (c["link"], c["index"])
        if k not in expected or k in caps:
            raise ValueError(f"a capsule for {k[0]} (collision {k[1]}) is not expected here, "
                             "or is there twice")
        radius = c.get("radius")
        if not isinstance(radius, (int, float)) or isinstance(radius, bool) or \
                not math.isfinite(radius) or not 0 < radius <= MAX_METRES:
            raise ValueError(f"the capsule of {k[0]} has radius {radius!r}, not a positive "
                             f"number up to {MAX_METRES:g} m")
        cap = MeshCapsule(_vector(c.get("a")), _vector(c.get("b")), float(radius))
        if c.get("mesh") != expected[k].digest:
            raise ValueError(f"the capsule of {k[0]} was fitted to another mesh")
        drawn = expected[k].drawn
        binary = expected[k].binary
        if not _encloses(cap, expected[k].sample) or \
                (drawn is not None and not _encloses(cap, drawn)) or \
                (binary is not None and not _encloses_binary(cap, binary, expected[k].scale)):
            raise ValueError(f"the capsule of {k[0]} does not enclose its mesh's vertices")
        caps[k] = cap
    missing = sorted(f"{k[0]} (collision {k[1]})" for k in expected if k not in caps)
    if missing:
        raise ValueError(f"it has no capsule for {', '.join(missing)}")
    return caps


def _candidates(launch_dir: Path, name: str) -> list[tuple[Path, str]]:
    """Where a cache ``name`` is, to try in this order: this launch folder, then the other
    folders of the launch root, this user's first (so that nobody else's can push ours out
    of the MAX_CANDIDATES tried), each newest first. Whether each may be trusted is
    read_private's to say."""
    me = os.geteuid()
    found = []
    try:
        folders = [launch_dir, *(f for f in launch_dir.parent.iterdir()
                                 if f.name != launch_dir.name)]
    except OSError:
        folders = [launch_dir]
    for folder in folders:
        try:
            mtime = (folder / name).lstat().st_mtime
            st = folder.lstat()
        except OSError:
            continue
        own = folder == launch_dir
        found.append((not own, not (stat.S_ISDIR(st.st_mode) and st.st_uid == me), -mtime,
                      str(folder), folder / name, "cache" if own else "previous launch"))
    found.sort()
    return [(path, label) for *_, path, label in found]


def _from_cache(launch_dir: Path, name: str, key: str,
                expected: dict[tuple[str, int], _Expected]
                ) -> tuple[dict[tuple[str, int], MeshCapsule], str] | None:
    """The capsules of the first cache that this user wrote in a private folder and that
    fits these meshes, and where it was; every other one tried is named in the log, once,
    and never used."""
    candidates = _candidates(launch_dir, name)
    for path, label in candidates[:MAX_CANDIDATES]:
        try:
            doc = json.loads(read_private(path, CACHE_MAX_BYTES))
            return _check_cache(doc, key, expected), label
        except FileNotFoundError:
            continue
        except UntrustedFile as exc:
            why = f"it may have been written by another user: {exc}"
        except OSError as exc:
            why = f"it cannot be read: {exc.strerror or exc}"
        except (ValueError, RecursionError) as exc:
            why = str(exc) if not isinstance(exc, json.JSONDecodeError) else \
                f"it is not JSON ({exc})"
        log.warning("collision cache %s not used (%s); the meshes are fitted instead",
                    path, why)
    if len(candidates) > MAX_CANDIDATES:
        log.warning("%d more collision caches named %s in %s not tried",
                    len(candidates) - MAX_CANDIDATES, name, launch_dir.parent)
    return None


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
    files, problems = _read_meshes(wanted, paths)
    usable = {(name, i): (g, files[paths[(name, i)]]) for name, i, g in wanted
              if paths[(name, i)] in files}
    rng = np.random.default_rng(secrets.randbits(128))  # unknown to whoever wrote a cache
    cacheable: dict[tuple[str, int], _Expected] = {}
    for k, (g, mesh) in usable.items():
        if mesh.sample is None:
            continue
        scale = np.ones(3) if g.scale is None else np.asarray(g.scale, dtype=float)
        drawn = _sample(mesh.data, paths[k].suffix.lower().lstrip("."), rng)
        binary = _binary_count(mesh.data) is not None
        cacheable[k] = _Expected(mesh.digest, mesh.sample * scale,
                                 None if drawn is None or binary else drawn * scale,
                                 1e-7 * max(1.0, float(np.abs(scale).max())),
                                 mesh.data if binary else None, scale)
    key = _cache_key(urdf_xml, [(k[0], k[1], g.mesh, mesh.digest)
                                for k, (g, mesh) in usable.items()])
    cache_name = f"collision_{key}.json"
    caps: dict[tuple[str, int], MeshCapsule] = {}
    source = "meshes"
    private = launch_dir is not None and untrusted_folder(launch_dir) is None
    if launch_dir is not None and cacheable:
        found = _from_cache(launch_dir, cache_name, key, cacheable)
        if found is not None:
            caps, source = found
            if source == "previous launch" and private:
                _write(launch_dir / cache_name, key, caps, cacheable)
    fitted = False
    for k, (g, mesh) in usable.items():
        if k in caps:
            continue
        try:
            vertices = _load_vertices(mesh.data, paths[k].suffix.lower()[1:], g.scale)
            if k in cacheable:  # the sample a later start checks is enclosed by construction
                vertices = np.vstack([vertices, cacheable[k].sample])
            caps[k] = fit_capsule(vertices)
            if k in cacheable:  # a later start's random draw is enclosed, whatever trimesh merged
                caps[k] = MeshCapsule(caps[k].a, caps[k].b, caps[k].radius + cacheable[k].slack)
            fitted = fitted or k in cacheable
        except Exception as exc:  # trimesh raises many kinds for a file it cannot read
            problems[k[0]] = f"mesh {g.mesh} could not be read ({type(exc).__name__}: {exc})"
    if len(caps) > len(cacheable) and source != "meshes":
        source = "meshes"  # some formats are always fitted (never cached)
    if fitted and launch_dir is not None:
        if not private:
            log.warning("collision cache not written: %s", untrusted_folder(launch_dir))
        elif all(k in caps for k in cacheable):
            _write(launch_dir / cache_name, key, caps, cacheable)
    return caps, problems, source


def _write(path: Path, key: str, caps: dict, cacheable: dict[tuple[str, int], _Expected]
           ) -> None:
    doc = {"version": CACHE_VERSION, "key": key,
           "capsules": [{"link": k[0], "index": k[1], "mesh": cacheable[k].digest,
                         "a": caps[k].a, "b": caps[k].b, "radius": caps[k].radius}
                        for k in cacheable]}
    try:
        write_atomic(path, json.dumps(doc), 0o600)
    except OSError as exc:
        log.warning("cannot write the collision cache in %s: %s", path.parent, exc)
