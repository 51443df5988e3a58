"""The loaded and checked description, cached by content: a relaunch of an unchanged package
skips xacro and the checks (about 150 ms of the default robot's 200 ms :func:`load`).

An entry holds what :func:`~plem_runtime.description.loader.load` returned (the
Description and its warnings) and everything that went into it, each checked again before
the entry is used:

- the key (the file's name and its first field): plem-runtime's version and the
  size and mtime of its description code, its top-level modules and xacro's (an edited
  checkout is another version), the package as named and the folder it resolved to, ``urdf_file:=``,
  ``srdf_file:=``, ``use_mock_hardware:=`` and the package path's variables;
- every file in the package's folder (the set of names, so that a new SRDF or config is
  seen, and each file's SHA-256; a file over :data:`HASH_MAX_BYTES`, a mesh, by its size,
  mtime, ctime and inode, which no write leaves unchanged);
- every file xacro opened for the URDF, the prefix probe and the SRDF (includes and
  ``xacro.load_yaml``, in any package: :func:`~plem_runtime.description.xacro_expand.recording`),
  hashed the same way, and every ``$(find pkg)`` resolved again to the same folder;
- every collision mesh resolved again to the same file, with its fingerprint;
- the registered hardware plugins, when a block names one that is not the RT driver's.

Only a load without errors is cached (an error is reported afresh each time). The cache is
``<launch root>/plem_description_cache_<uid>/description_<key>.pickle``, written atomically
(0600) in a folder made 0700. The launch root is shared (``/tmp``), so an entry is read only
when this user wrote it in a private folder (:func:`plem_runtime.trusted_files.read_private`,
as the collision cache): then it is the user's own pickle, as trusted as their own code.
Any other, or one that cannot be read or decoded, is named in a WARNING and not used.
"""

from __future__ import annotations

import base64
import hashlib
import importlib.util
import json
import os
import pickle
import stat
from pathlib import Path

from plem_runtime import __version__
from plem_runtime.atomicio import write_atomic
from plem_runtime.description.package_path import PackagePath, resolve_mesh
from plem_runtime.errors import PackageNotFoundError
from plem_runtime.trusted_files import UntrustedFile, read_private, untrusted_folder

CACHE_VERSION = 1
#: Files up to this size are fingerprinted by their bytes' SHA-256, larger ones by stat.
HASH_MAX_BYTES = 1 << 20
#: A package folder with more files than this is not cached (its walk would cost more
#: than the load it saves).
MAX_FILES = 5000
ENTRY_MAX_BYTES = 64 << 20
PATH_VARIABLES = ("PLEM_PACKAGE_PATH", "AMENT_PREFIX_PATH", "ROS_PACKAGE_PATH")

#: Counts of this process's lookups (tests read them).
STATS = {"hit": 0, "miss": 0}


def folder(root: Path) -> Path:
    """This user's cache folder under the launch root."""
    return root / f"plem_description_cache_{os.geteuid()}"


def _fingerprint(path: str) -> str:
    try:
        st = os.stat(path)
    except OSError:
        return "missing"
    if not stat.S_ISREG(st.st_mode):  # never opened: a FIFO would block
        return f"kind {stat.S_IFMT(st.st_mode):o}"
    if st.st_size > HASH_MAX_BYTES:
        return f"stat {st.st_size} {st.st_mtime_ns} {st.st_ctime_ns} {st.st_ino}"
    try:
        with open(path, "rb") as f:
            return hashlib.sha256(f.read(HASH_MAX_BYTES + 1)).hexdigest()
    except OSError:
        return "unreadable"


def _code_version() -> list:
    """plem-runtime's version, and its description code's and xacro's files by size and
    mtime: a pickle of one code is not read by another."""
    here = Path(__file__).parent
    files = sorted([*here.glob("*.py"), *here.parent.glob("*.py")])  # and plugins, dofs...
    spec = importlib.util.find_spec("xacro")
    if spec is not None and spec.origin:
        files.append(Path(spec.origin))
    out: list = [__version__, CACHE_VERSION]
    for f in files:
        try:
            st = f.stat()
            out.append([f.name, st.st_size, st.st_mtime_ns])
        except OSError:
            out.append([f.name, None])
    return out


def _override(value: str | None) -> str | None:
    """An override as discovery opens it: a relative one names another file in another
    working directory."""
    return None if value is None else str(Path(value).expanduser().absolute())


def _key(ref: str, package: Path, kw: dict) -> str:
    material = {"code": _code_version(), "ref": ref, "package": str(package),
                "args": {"urdf_file": _override(kw.get("urdf_file")),
                         "srdf_file": _override(kw.get("srdf_file")),
                         "mock_hardware": bool(kw.get("mock_hardware"))},
                "env": {v: os.environ.get(v) for v in PATH_VARIABLES}}
    return hashlib.sha256(json.dumps(material, sort_keys=True).encode()).hexdigest()


def _tree(root: Path) -> list[str] | None:
    """Every file under the package folder (links followed, as discovery does), or None
    when there are more than MAX_FILES."""
    out: list[str] = []
    for base, dirs, files in os.walk(root, followlinks=True):
        dirs.sort()
        out.extend(os.path.join(base, f) for f in sorted(files))
        if len(out) > MAX_FILES:
            return None
    return out


def _meshes(description, pp: PackagePath) -> dict[str, str | None]:
    uris = {g.mesh for link in description.model.links.values() for g in link.collisions
            if g.kind == "mesh" and g.mesh}
    out = {}
    for uri in sorted(uris):
        found = resolve_mesh(uri, pp)
        out[uri] = str(found) if found is not None else None
    return out


def _plugins(description, mock: bool) -> list[str] | None:
    from plem_runtime.plugins import BUILTIN_HARDWARE, HARDWARE_GROUP, installed

    if mock or all(b.plugin == BUILTIN_HARDWARE for b in description.model.ros2_control):
        return None
    return sorted(installed(HARDWARE_GROUP))


def _inputs(description, reads: list, pp: PackagePath, kw: dict) -> dict | None:
    """Everything the load read, to check again (None: not cacheable)."""
    tree = _tree(description.package.path)
    if tree is None:
        return None
    files = set(tree)
    finds: dict[str, str] = {}
    for top, includes, found in reads:
        files.add(str(top))
        files.update(str(p) for p in includes)
        finds.update({name: str(path) for name, path in found.items()})
    for f in (description.files.urdf, description.files.srdf):
        if f is not None:
            files.add(str(f))
    meshes = _meshes(description, pp)
    files.update(p for p in meshes.values() if p is not None)
    return {"tree": tree, "files": {f: _fingerprint(f) for f in sorted(files)},
            "finds": finds, "meshes": meshes,
            "plugins": _plugins(description, bool(kw.get("mock_hardware")))}


def _changed(inputs: dict, description, pp: PackagePath, kw: dict) -> str | None:
    """What changed since the entry was written, or None."""
    if _tree(description.package.path) != inputs["tree"]:
        return "a file was added to or removed from the package"
    for f, fp in inputs["files"].items():
        if _fingerprint(f) != fp:
            return f"{f} changed"
    for name, path in inputs["finds"].items():
        try:
            if str(pp.find(name).path) != path:
                return f"$(find {name}) resolves elsewhere"
        except PackageNotFoundError:
            return f"$(find {name}) no longer resolves"
    if _meshes(description, pp) != inputs["meshes"]:
        return "a mesh resolves elsewhere"
    if _plugins(description, bool(kw.get("mock_hardware"))) != inputs["plugins"]:
        return "the installed hardware plugins changed"
    return None


def _read(path: Path, key: str, pp: PackagePath, kw: dict, notes: list[str]):
    """(description, warnings) from the entry at ``path``, or None (a miss; an entry that
    may not or cannot be used is named in ``notes``)."""
    if not os.path.lexists(path):
        return None
    try:
        raw = read_private(path, ENTRY_MAX_BYTES)
    except FileNotFoundError:
        return None
    except UntrustedFile as exc:
        notes.append(f"WARNING: description cache {path} not used (it may have been written "
                     f"by another user: {exc}); the package is checked instead")
        return None
    except OSError as exc:
        notes.append(f"WARNING: description cache {path} not used (it cannot be read: "
                     f"{exc.strerror or exc}); the package is checked instead")
        return None
    try:
        entry = pickle.loads(base64.b64decode(raw, validate=True))
        if not isinstance(entry, dict) or entry.get("key") != key:
            raise ValueError("it is not this package's entry")
        description, warnings, inputs = entry["description"], entry["warnings"], \
            entry["inputs"]
        changed = _changed(inputs, description, pp, kw)
    except Exception as exc:  # a corrupt or foreign file: anything unpickling can raise
        notes.append(f"WARNING: description cache {path} not used (it is corrupt: "
                     f"{type(exc).__name__}: {str(exc)[:200]}); the package is checked "
                     "instead")
        return None
    if changed:
        notes.append(f"INFO: description cache: miss ({changed})")
        return None
    return description, list(warnings)


def _write(where: Path, path: Path, entry: dict, notes: list[str]) -> None:
    if not where.parent.is_dir():  # (the launch folder is made in it first)
        return
    try:
        where.mkdir(mode=0o700, exist_ok=True)
        problem = untrusted_folder(where)
        if problem:
            notes.append(f"WARNING: description cache not written ({problem})")
            return
        text = base64.b64encode(pickle.dumps(entry, protocol=pickle.HIGHEST_PROTOCOL))
        write_atomic(path, text.decode("ascii"), mode=0o600)
    except OSError as exc:
        notes.append(f"WARNING: description cache not written ({exc.strerror or exc})")


def load_cached(ref: str, root: Path | None, **kw):
    """:func:`~plem_runtime.description.loader.load` through the cache under ``root`` (the
    launch root; None: no cache). Returns (description, warnings, notes, save): the notes
    are the cache's own log lines (``INFO: ...``, ``WARNING: ...``); ``save()`` writes a
    missed entry and returns its own notes. The caller saves once its launch folder is made
    (``--print`` never: it writes nothing), so a launch refused before that leaves nothing."""
    from plem_runtime.description.loader import load
    from plem_runtime.description.xacro_expand import recording

    pp = PackagePath()
    notes: list[str] = []
    try:
        package = pp.resolve(ref).path
    except PackageNotFoundError:
        root = None  # load reports it, with the spec's finding
    if root is None:
        description, warnings = load(ref, package_path=pp, **kw)
        return description, warnings, notes, list
    key = _key(ref, package, kw)
    where = folder(root)
    path = where / f"description_{key[:32]}.pickle"
    hit = _read(path, key, pp, kw, notes)
    if hit is not None:
        STATS["hit"] += 1
        notes.append(f"INFO: description cache: hit ({path.name}): xacro and the checks "
                     "skipped")
        return (*hit, notes, list)
    STATS["miss"] += 1
    with recording() as reads:
        description, warnings = load(ref, package_path=pp, **kw)
    inputs = _inputs(description, reads, pp, kw)
    if not any(n.startswith("INFO: description cache: miss") for n in notes):
        notes.append("INFO: description cache: miss (no entry): the package was checked")

    def save() -> list[str]:
        out: list[str] = []
        if inputs is None:
            out.append(f"INFO: description cache: not written (more than {MAX_FILES} "
                       "files in the package)")
        else:
            _write(where, path, {"key": key, "description": description,
                                 "warnings": list(warnings), "inputs": inputs}, out)
        return out

    return description, warnings, notes, save
